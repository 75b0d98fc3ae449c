"""Config sections of the hitch control path."""

from __future__ import annotations

from dataclasses import dataclass

from ecu.configlib import Section, bounded, choice, section, sections, text


@dataclass(frozen=True)
class GainRow(Section):
    """One row of the gain schedule: gains used from ``speed_mps`` upwards."""

    speed_mps: float = bounded(0.0, 0.0, 20.0, "m/s")
    kp: float = bounded(1.0, 0.0, 100.0)
    ki: float = bounded(4.0, 0.0, 100.0)
    kd: float = bounded(0.5, 0.0, 100.0)


@dataclass(frozen=True)
class PidConfig(Section):
    """Thesis PID form: u = Kp e + Ki/N sum(last N e) + Kd/M sum(last M de)."""

    kp: float = bounded(1.0, 0.0, 100.0)
    ki: float = bounded(4.0, 0.0, 100.0)
    kd: float = bounded(0.5, 0.0, 100.0)
    ki_hold: float = bounded(0.0, 0.0, 100.0, "1/s",
                             "true integral beside the thesis's 1 s window: units per cm of "
                             "error per second, kept until the error is gone (0 = the thesis "
                             "form); see ecu.control.pid, 'Holding a steady hitch angle'")
    n_integral: int = bounded(16, 1, 1000)
    m_derivative: int = bounded(8, 1, 1000)
    rate_hz: float = bounded(16.0, 1.0, 200.0, "Hz")
    output_limit: float = bounded(100.0, 0.0, 1e6)
    integral_limit: float = bounded(100.0, 0.0, 1e6)
    schedule: tuple[GainRow, ...] = sections(GainRow)

    def cross_check(self) -> list[str]:
        out = []
        speeds = [row.speed_mps for row in self.schedule]
        for i in range(1, len(speeds)):
            if speeds[i] <= speeds[i - 1]:
                out.append(f"schedule[{i}].speed_mps: expected > {speeds[i - 1]:g} m/s "
                           f"(rows sorted by speed), got {speeds[i]:g}")
        return out


@dataclass(frozen=True)
class PwmConfig(Section):
    """Analog controller voltages (Sukup Auto-Guide: 0.10..8.0 V on a 9.7 V supply)."""

    supply_voltage: float = bounded(9.7, 1.0, 30.0, "V")
    min_voltage: float = bounded(0.10, 0.0, 30.0, "V")
    max_voltage: float = bounded(8.0, 0.0, 30.0, "V")
    centre_voltage: float = bounded(4.05, 0.0, 30.0, "V")
    volts_per_unit: float = bounded(0.04, 0.0, 10.0, "V", "volts per unit of controller output")

    def cross_check(self) -> list[str]:
        out = []
        if self.max_voltage > self.supply_voltage:
            out.append(f"max_voltage: expected <= supply_voltage {self.supply_voltage:g} V, got {self.max_voltage:g}")
        if self.min_voltage > self.max_voltage:
            out.append(f"min_voltage: expected <= max_voltage {self.max_voltage:g} V, got {self.min_voltage:g}")
        if not (self.min_voltage <= self.centre_voltage <= self.max_voltage):
            out.append(f"centre_voltage: expected {self.min_voltage:g}..{self.max_voltage:g} V, "
                       f"got {self.centre_voltage:g}")
        return out


@dataclass(frozen=True)
class SerialConfig(Section):
    """The USB serial link to the AVR firmware."""

    port: str = text("/dev/ttyUSB0", "the PWM board: any pyserial URL (/dev/ttyUSB0, a pty "
                                     "path; loop:// only echoes, it is not a firmware)")
    baudrate: int = bounded(115200, 1200, 2_000_000, "bit/s")
    reply_timeout_s: float = bounded(0.05, 0.001, 5.0, "s")
    reconnect_s: float = bounded(1.0, 0.05, 60.0, "s")
    neutral_duty: int = bounded(-1, -1, 255, "",
                                "firmware neutral duty (-1 = the duty of pwm.centre_voltage)")
    firmware_timeout_ms: int = bounded(250, 50, 2000, "ms")
    connect_grace_s: float = bounded(2.5, 0.0, 30.0, "s",
                                     "after opening the port, time allowed for the board to boot "
                                     "(an Uno resets on DTR) before missing replies count")
    max_missed_replies: int = bounded(3, 1, 100, "",
                                      "consecutive missing replies that mark the link down")


@dataclass(frozen=True)
class HitchConfig(Section):
    """Which output drives the hitch, and its settings."""

    output: str = choice("pwm", ("pwm", "j1939", "canopen"))
    pid: PidConfig = section(PidConfig)
    pwm: PwmConfig = section(PwmConfig)
    serial: SerialConfig = section(SerialConfig)
    controller_name_function: int = bounded(130, 0, 255, "",
                                            "NAME function code of the J1939 hitch controller")
    canopen_node_id: int = bounded(16, 1, 127)
    canopen_eds: str = text("", "EDS of the CANopen valve ('' = the one shipped in dbc/)")
    heartbeat_timeout_s: float = bounded(0.3, 0.01, 10.0, "s")
    command_timeout_s: float = bounded(0.25, 0.01, 10.0, "s",
                                       "host watchdog: no command() for this long -> neutral")
    j1939_mode: str = choice("lateral", ("lateral", "valve"),
                             "J1939 command: lateral position set-point or valve command in %")
    # The J1939 lateral set-point is the stabilizer cylinder position in % of half stroke
    # (+-100 % = +-75 deg on the thesis rig), a position the controller servos to: the same
    # thing the analog Auto-Guide does with its guidance voltage.  So the J1939 gain is the
    # analog path's: 0.04 V/unit (pwm.volts_per_unit) x 12.63 deg/V (sensitivity knob 5) =
    # 0.505 deg/unit = 0.67 % of 75 deg.  1 %/unit (0.75 deg/unit, 1.5 x the analog loop gain)
    # drives the 22 deg/s cylinder into rate saturation and the loop into a growing oscillation.
    j1939_percent_per_unit: float = bounded(
        0.67, 0.0, 100.0, "%",
        "J1939 output: % per unit of PID output (lateral: % of half stroke, 0.67 = the analog "
        "path's 0.505 deg/unit at 75 deg; valve: % of full flow)")
    status_timeout_s: float = bounded(0.5, 0.01, 10.0, "s",
                                      "J1939/CANopen: no status from the controller -> degraded")
    # The CANopen valve runs axis (cylinder) position control (dbc/valve.eds): its set-point
    # 0x6300.1 is the cylinder position in % of half stroke, a position it servos to, like the
    # J1939 lateral set-point and the analog Auto-Guide's guidance voltage.  So its gain is the
    # analog path's too: 0.505 deg/unit = 0.67 % of 75 deg (see j1939_percent_per_unit).
    canopen_percent_per_unit: float = bounded(
        0.67, 0.0, 100.0, "%",
        "CANopen output: cylinder position set-point in % of half stroke per unit of PID "
        "output (0.67 = the analog path's 0.505 deg/unit at 75 deg)")
