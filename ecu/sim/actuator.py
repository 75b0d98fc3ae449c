"""A hydraulic cylinder behind a proportional valve, with an optional position loop.

The shared actuator model of the emulated digital hitch controllers (the CANopen valve
:mod:`ecu.sim.valve_canopen`; the J1939 controller :mod:`ecu.sim.hitch_j1939` runs the same
equations).  Units: ``position_pct`` in % of half stroke (+-100 %; on the thesis rig +-75 deg
of stabilizer angle), ``valve_pct`` in % of full flow (+-100 %), ``rate_pct_per_s`` the
cylinder speed at full flow (% of half stroke per s; the rig's 22 deg/s = 29.3 %/s).

* :meth:`ServoCylinder.servo` -- the controller's own position loop:
  ``valve = clamp(gain_per_s * (target - position) / rate * 100, +-100 %)`` (full flow beyond
  ``rate / gain_per_s`` % of error, proportional inside; the default 40/s with the rig's
  29.3 %/s saturates beyond 0.73 % = 0.55 deg), never overshooting the target within a step,
  with a deadband against hunting: the valve opens when the error exceeds ``deadband_pct``
  and closes again within ``deadband_pct / 10`` (like the analog Auto-Guide's hysteresis);
* :meth:`ServoCylinder.flow` -- a valve (flow) command applied as it is;
* :meth:`ServoCylinder.hold` -- valve closed, the cylinder holds.
"""

from __future__ import annotations

from ecu.errors import check_range


class ServoCylinder:
    """Cylinder position and valve state; time steps ``dt`` (s) are passed in."""

    def __init__(self, rate_pct_per_s: float, gain_per_s: float = 40.0,
                 deadband_pct: float = 0.5) -> None:
        check_range("rate_pct_per_s", rate_pct_per_s, 0.1, 100_000.0, "%/s")
        check_range("gain_per_s", gain_per_s, 0.1, 1_000.0, "1/s")
        check_range("deadband_pct", deadband_pct, 0.0, 20.0, "%")
        self.rate = rate_pct_per_s
        self.gain_per_s = gain_per_s
        self.deadband_pct = deadband_pct
        self.position_pct = 0.0
        self.valve_pct = 0.0
        self.servoing = False

    def _servo_valve(self, target_pct: float) -> float:
        err = target_pct - self.position_pct
        if self.servoing and abs(err) <= self.deadband_pct / 10.0:
            self.servoing = False
        elif not self.servoing and abs(err) > self.deadband_pct:
            self.servoing = True
        if not self.servoing:
            return 0.0
        return max(-100.0, min(100.0, self.gain_per_s * err / self.rate * 100.0))

    def servo(self, target_pct: float, dt: float) -> float:
        """Run the position loop toward ``target_pct`` for ``dt`` s; returns the position (%)."""
        target_pct = max(-100.0, min(100.0, target_pct))
        self.valve_pct = self._servo_valve(target_pct)
        step = self.valve_pct / 100.0 * self.rate * max(0.0, dt)
        if self.servoing:   # the position loop never overshoots its target within a step
            err = target_pct - self.position_pct
            step = max(-abs(err), min(abs(err), step))
        return self._move(step)

    def flow(self, valve_pct: float, dt: float) -> float:
        """Apply a valve command (% of full flow) for ``dt`` s; returns the position (%)."""
        self.servoing = False
        self.valve_pct = max(-100.0, min(100.0, valve_pct))
        return self._move(self.valve_pct / 100.0 * self.rate * max(0.0, dt))

    def hold(self) -> float:
        """Close the valve: the cylinder holds; returns the position (%)."""
        self.servoing = False
        self.valve_pct = 0.0
        return self.position_pct

    def _move(self, step: float) -> float:
        self.position_pct = max(-100.0, min(100.0, self.position_pct + step))
        return self.position_pct
