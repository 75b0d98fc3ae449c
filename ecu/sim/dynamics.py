"""Implement, hitch and analog-controller dynamics of the thesis rig (pure Python, time in s).

Axes: ``y`` is lateral in the field frame, metres, positive towards the side the row cameras'
lateral pixel index grows (so a positive row offset asks for a positive move).  ``x`` is along
the rows.  Angles are degrees; a positive stabilizer angle steers the tool-bar towards +y.

Three hitch kinematics (``ImplementConfig.hitch``):

``stabilizer`` (the thesis rig, default)
    The tool-bar floats laterally on the three-point linkage (parallel sway, no yaw) and two
    stabilizer discs 1.65 m behind it, steered together by one cylinder, carry it sideways
    through the soil.  A disc rolling at angle ``d`` moves the frame sideways at ``v sin d``; the
    discs slip a little (``steer_gain`` < 1), and the linkage pulls the tool-bar back behind the
    tractor over a relaxation distance ``L`` (a towed implement follows its hitch with a first
    order lag in distance)::

        dy/dt = steer_gain * v * sin(d) + (y_tractor - y) * v / L,   |y - y_tractor| <= sway

    So at a steady angle the tool-bar settles ``steer_gain * L * sin(d)`` to the side of the
    tractor (0.34 m at 10 deg), and the time to get there shrinks with speed: a hitch whose
    authority grows with speed, as the real one does.
``pivot``
    Tool-pivoting guidance (Sunco AcuraTrak style; SARE, *Steel in the Field*, "Tool-Pivoting
    Guidance"): two opposing hydraulic cylinders push and pull the implement's two lower
    hitch points, so the whole implement, tool-bar and cameras, turns about the hitch pivot
    (``pivot_distance_m`` ahead of the tool-bar) by the hitch angle ``h`` (the actuator,
    +-``pivot_travel_deg`` at ``pivot_rate_deg_s``); the three-point arms are left loose and
    rigid stabilizing coulters on the implement anchor its rear, so the implement travels the
    way it points.  The linkage sways parallel (no yaw), as for the stabilizer rig, so the
    implement's yaw from the rows is the hitch angle, ``p = h``; the tool-bar (the coulters'
    anchor) moves sideways at ``steer_gain * v * sin(p)`` (the coulters slip like the discs)
    and the loose arms pull it back behind the tractor over ``relaxation_m`` (with the soil's
    side push, as for the stabilizer rig)::

        dy/dt = steer_gain * v * sin(p) + (y_tractor + side - y) * v / L

    A pivot hitch moves the tool sideways by yawing it: per degree as the stabilizer discs do
    (so the same controller gains hold), but the tool-bar and its cameras turn with it, which
    the row-camera orientation compensates (:mod:`ecu.vision.orientation`).  A change of the
    hitch angle swings the front about the anchored rear: the tool-bar does not jump.
``sideshift``
    A cylinder shifts the tool-bar sideways relative to the tractor at a limited rate; the
    "angle" input is then a lateral set-point: full travel = full stroke.

The stabilizer cylinder (:class:`Cylinder`) is rate-limited (22 deg/s at full valve) and
travel-limited (+-75 deg); a pivot hitch's cylinders by ``pivot_rate_deg_s`` and
``pivot_travel_deg``.  The analog controller (:class:`AnalogController`) of an Auto-Guide
style hitch compares the guidance-signal voltage with its potentiometer: target angle =
``(V - V_centre) * deg_per_V + tracking_deg``, sensitivity knob 1..10 = 7.7..18.8 deg/V,
tracking knob -3..+3 = -25..+25 deg, and runs the valve bang-bang with hysteresis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecu.errors import check_range
from ecu.sim.config import AnalogControllerConfig, ImplementConfig

SENSITIVITY_DEG_PER_V = (7.7, 18.8)   # knob 1 and knob 10
TRACKING_DEG = 25.0                   # knob +-3


def sensitivity_deg_per_v(knob: float) -> float:
    """Auto-Guide sensitivity knob (1..10) -> degrees of stabilizer per volt (7.7..18.8)."""
    check_range("sensitivity", knob, 1.0, 10.0)
    lo, hi = SENSITIVITY_DEG_PER_V
    return lo + (hi - lo) * (knob - 1.0) / 9.0


def tracking_deg(knob: float) -> float:
    """Auto-Guide tracking knob (-3..+3) -> angle bias in degrees (-25..+25)."""
    check_range("tracking", knob, -3.0, 3.0)
    return TRACKING_DEG * knob / 3.0


class Cylinder:
    """The stabilizer cylinder: angle in deg, rate-limited and travel-limited.

    Drive it with a valve command in -1..+1 (fraction of full flow, sign = direction).
    """

    def __init__(self, travel_deg: float = 75.0, rate_deg_s: float = 22.0,
                 angle_deg: float = 0.0, lag_s: float = 0.0) -> None:
        self.travel_deg = float(travel_deg)
        self.rate_deg_s = float(rate_deg_s)
        self.angle_deg = max(-self.travel_deg, min(self.travel_deg, float(angle_deg)))
        self.lag_s = float(lag_s)
        self.flow = 0.0      # the flow actually reaching the cylinder, fraction of full

    def step(self, valve: float, dt_s: float) -> float:
        """Move for ``dt_s`` seconds at ``valve`` (-1..1) of full speed; return the angle (deg).

        With ``lag_s`` > 0 the flow follows the valve command with that first-order lag (spool
        travel and hose compliance): it keeps flowing a little after the valve closes."""
        v = max(-1.0, min(1.0, float(valve)))
        if self.lag_s > 0.0:
            v = self.flow = self.flow + (v - self.flow) * (1.0 - math.exp(-dt_s / self.lag_s))
        self.angle_deg += v * self.rate_deg_s * dt_s
        self.angle_deg = max(-self.travel_deg, min(self.travel_deg, self.angle_deg))
        return self.angle_deg

    def servo(self, target_deg: float, dt_s: float, gain_per_s: float = 8.0) -> float:
        """Proportional valve towards ``target_deg`` (a digital controller); rate-limited."""
        err = float(target_deg) - self.angle_deg
        want = err * gain_per_s / self.rate_deg_s if self.rate_deg_s > 0 else 0.0
        return self.step(max(-1.0, min(1.0, want)), dt_s)


class AnalogController:
    """Auto-Guide style analog controller: guidance voltage vs. stabilizer potentiometer.

    ``valve(voltage, angle_deg)`` returns -1, 0 or +1: open fully one way or the other, or close.
    The valve opens when the angle error exceeds ``hysteresis_on_deg`` and closes when it falls
    within ``hysteresis_off_deg``.  A voltage outside ``min_voltage..max_voltage`` (signal lost,
    wire cut, supply fault) closes the valve: the hitch holds.
    """

    def __init__(self, cfg: AnalogControllerConfig | None = None) -> None:
        self.cfg = cfg or AnalogControllerConfig()
        self.deg_per_v = sensitivity_deg_per_v(self.cfg.sensitivity)
        self.bias_deg = tracking_deg(self.cfg.tracking)
        self._moving = 0
        self.signal_ok = True

    def target_deg(self, voltage: float) -> float:
        """The stabilizer angle this guidance voltage asks for (deg)."""
        return (float(voltage) - self.cfg.centre_voltage) * self.deg_per_v + self.bias_deg

    def valve(self, voltage: float, angle_deg: float) -> int:
        """Valve direction for the present voltage (V) and potentiometer angle (deg)."""
        c = self.cfg
        if not (c.min_voltage <= voltage <= c.max_voltage) or math.isnan(voltage):
            self.signal_ok = False
            self._moving = 0
            return 0
        self.signal_ok = True
        err = self.target_deg(voltage) - angle_deg
        if self._moving:
            if abs(err) <= c.hysteresis_off_deg or (err > 0) != (self._moving > 0):
                self._moving = 0
        if not self._moving and abs(err) > c.hysteresis_on_deg:
            self._moving = 1 if err > 0 else -1
        return self._moving


@dataclass
class ImplementState:
    """Where the implement is (field frame)."""

    y_m: float = 0.0          # tool-bar centre, lateral
    yaw_rad: float = 0.0      # implement yaw relative to the rows (pivot model only), + = its
    #                           front turned towards +y
    x_m: float = 0.0          # distance travelled along the rows


class Implement:
    """Tool-bar kinematics for one of the three hitch kinds (see the module docstring).

    ``step(dt_s, tractor_y_m, speed_mps, actuator)`` advances the state; ``actuator`` is the
    stabilizer angle (deg) for ``stabilizer``, the hitch angle (deg) for ``pivot``, and the
    stabilizer angle read as a fraction of travel -> fraction of stroke for ``sideshift``.
    """

    def __init__(self, cfg: ImplementConfig | None = None, y_m: float = 0.0) -> None:
        self.cfg = cfg or ImplementConfig()
        self.state = ImplementState(y_m=y_m)
        self._shift_m = 0.0

    @property
    def y_m(self) -> float:
        return self.state.y_m

    def step(self, dt_s: float, tractor_y_m: float, speed_mps: float, actuator_deg: float,
             side_m: float = 0.0) -> float:
        """Advance ``dt_s`` s; return the tool-bar's lateral position (m, field frame).

        ``side_m``: the soil's side force on the tool-bar as the lateral displacement (m) it
        causes through the linkage's compliance (:mod:`ecu.sim.disturbance`): the point the
        linkage pulls a floating (stabilizer, pivot on its loose arms) tool-bar back to moves by
        it; the side-shift cylinder holds the tool-bar, so there it is ignored."""
        c = self.cfg
        s = self.state
        v = max(0.0, float(speed_mps))
        s.x_m += v * dt_s
        if c.hitch in ("stabilizer", "pivot"):
            if c.hitch == "pivot":
                # the hitch cylinders set the implement's angle on the (parallel-swaying)
                # linkage, which is its yaw from the rows; the coulters make it travel the way
                # it points, as the stabilizer discs carry the tool-bar at their angle
                s.yaw_rad = d = math.radians(max(-c.pivot_travel_deg,
                                                 min(c.pivot_travel_deg, actuator_deg)))
            else:
                d = math.radians(max(-c.travel_deg, min(c.travel_deg, actuator_deg)))
            vy = c.steer_gain * v * math.sin(d) + \
                (tractor_y_m + side_m - s.y_m) * v / c.relaxation_m
            y = s.y_m + vy * dt_s
            lim = c.sway_limit_cm / 100.0
            s.y_m = max(tractor_y_m - lim, min(tractor_y_m + lim, y))
        else:  # sideshift
            target = c.sideshift_stroke_cm / 100.0 * (actuator_deg / c.travel_deg)
            step = c.sideshift_rate_cm_s / 100.0 * dt_s
            self._shift_m += max(-step, min(step, target - self._shift_m))
            lim = c.sideshift_stroke_cm / 100.0
            self._shift_m = max(-lim, min(lim, self._shift_m))
            s.y_m = tractor_y_m + self._shift_m
        return s.y_m


class HitchRig:
    """Cylinder + analog controller + implement: the PWM path's physical side.

    ``step(dt_s, voltage, tractor_y_m, speed_mps)`` runs the analog controller on the guidance
    voltage, moves the cylinder and the implement.  For the digital controllers use
    ``step_target`` with the stabilizer angle they command.
    """

    def __init__(self, implement: ImplementConfig | None = None,
                 analog: AnalogControllerConfig | None = None) -> None:
        self.implement = Implement(implement)
        ic = self.implement.cfg
        self.controller = AnalogController(analog)
        # a pivot hitch's cylinders swing the implement (its potentiometer reads that angle)
        travel, rate = (ic.pivot_travel_deg, ic.pivot_rate_deg_s) if ic.hitch == "pivot" else \
            (ic.travel_deg, ic.rate_deg_s)
        self.cylinder = Cylinder(travel, rate, lag_s=self.controller.cfg.valve_lag_s)
        #: the soil's side push (m, see :meth:`Implement.step`), set by the simulator each step
        self.side_m = 0.0

    def step(self, dt_s: float, voltage: float, tractor_y_m: float, speed_mps: float) -> float:
        """One physics step on the analog path; returns the tool-bar lateral position (m)."""
        valve = self.controller.valve(voltage, self.cylinder.angle_deg)
        self.cylinder.step(valve, dt_s)
        return self.implement.step(dt_s, tractor_y_m, speed_mps, self.cylinder.angle_deg,
                                   self.side_m)

    def step_target(self, dt_s: float, target_deg: float, tractor_y_m: float,
                    speed_mps: float) -> float:
        """One physics step with a digital controller servoing the cylinder to ``target_deg``."""
        self.cylinder.servo(target_deg, dt_s)
        return self.implement.step(dt_s, tractor_y_m, speed_mps, self.cylinder.angle_deg,
                                   self.side_m)

    def step_angle(self, dt_s: float, angle_deg: float, tractor_y_m: float,
                   speed_mps: float) -> float:
        """One physics step with the angle given directly (an emulator moved the cylinder)."""
        self.cylinder.angle_deg = max(-self.cylinder.travel_deg,
                                      min(self.cylinder.travel_deg, float(angle_deg)))
        return self.implement.step(dt_s, tractor_y_m, speed_mps, self.cylinder.angle_deg,
                                   self.side_m)
