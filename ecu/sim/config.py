"""Config sections of the closed-loop simulator (`ecu simulate`): field, driver, implement rig.

Every number is bounded; the defaults describe the thesis rig (two stabilizers 1.65 m behind the
tool-bar, 1.48 m apart, one cylinder, +-75 deg at most 22 deg/s, a Sukup Auto-Guide style analog
controller) in soy under 10 cm with medium weeds at 6 km/h.
"""

from __future__ import annotations

from dataclasses import dataclass

from ecu.configlib import Section, bounded, choice, section


@dataclass(frozen=True)
class ImplementConfig(Section):
    """Implement and hitch kinematics (see :mod:`ecu.sim.dynamics`)."""

    REMOVED = {"stabilizer_distance_m": "only the old drawbar-pin pivot model read it; the "
                                        "stabilizer rig's lateral dynamics are its steer_gain "
                                        "and relaxation_m"}

    hitch: str = choice("stabilizer", ("stabilizer", "pivot", "sideshift"),
                        "stabilizer: floating tool-bar steered by stabilizer discs (thesis rig); "
                        "pivot: hitch cylinders turn the implement about its hitch pivot and "
                        "its coulters carry it the way it points (tool-pivoting guidance); "
                        "sideshift: cylinder shifts it")
    travel_deg: float = bounded(75.0, 1.0, 89.0, "deg", "stabilizer travel each side")
    rate_deg_s: float = bounded(22.0, 0.1, 500.0, "deg/s", "cylinder speed at full valve")
    steer_gain: float = bounded(0.8, 0.0, 2.0, "",
                                "lateral velocity per v*sin(angle): <1 means the discs slip")
    relaxation_m: float = bounded(2.5, 0.05, 100.0, "m",
                                  "travel over which the linkage pulls the tool-bar back behind "
                                  "the tractor (1/e distance)")
    sway_limit_cm: float = bounded(30.0, 1.0, 200.0, "cm", "lateral float of the linkage each side")
    pivot_distance_m: float = bounded(1.2, 0.1, 10.0, "m",
                                      "pivot hitch: the hitch pivot ahead of the tool-bar")
    pivot_travel_deg: float = bounded(10.0, 0.5, 30.0, "deg",
                                      "pivot hitch: swing of the implement each side (AcuraTrak "
                                      "style: 5, up to 10)")
    pivot_rate_deg_s: float = bounded(20.0, 0.1, 500.0, "deg/s",
                                      "pivot hitch: swing rate at full valve (a full swing in "
                                      "about 1 s, like the stabilizer rig's 22 deg/s cylinder)")
    angle_sensor_noise_deg: float = bounded(0.02, 0.0, 5.0, "deg",
                                            "pivot hitch, orientation.source bus: standard "
                                            "deviation of the hitch angle sensor's white noise "
                                            "per message (a Hall-effect rotary sensor's "
                                            "repeatability is a few hundredths of a degree)")
    angle_sensor_offset_deg: float = bounded(0.1, -5.0, 5.0, "deg",
                                             "pivot hitch, orientation.source bus: the sensor's "
                                             "zero error, what is left of zeroing it with the "
                                             "tool-bar set straight along the rows by eye "
                                             "(0.1 deg = 1.7 mm over a 1 m bar)")
    sideshift_stroke_cm: float = bounded(30.0, 1.0, 200.0, "cm", "side-shift travel each side")
    sideshift_rate_cm_s: float = bounded(12.0, 0.1, 200.0, "cm/s")


@dataclass(frozen=True)
class AnalogControllerConfig(Section):
    """The hitch's own analog controller (Auto-Guide style): compares the guidance signal voltage
    with its potentiometer on the stabilizer and runs the valve bang-bang with hysteresis."""

    sensitivity: float = bounded(5.0, 1.0, 10.0, "", "knob 1..10 = 7.7..18.8 deg/V")
    tracking: float = bounded(0.0, -3.0, 3.0, "", "knob -3..+3 = -25..+25 deg of bias")
    centre_voltage: float = bounded(4.05, 0.0, 30.0, "V", "signal of a centred row")
    min_voltage: float = bounded(0.10, 0.0, 30.0, "V", "below this the signal is lost: hold")
    max_voltage: float = bounded(8.0, 0.0, 30.0, "V", "above this the signal is lost: hold")
    hysteresis_on_deg: float = bounded(0.6, 0.0, 20.0, "deg", "valve opens beyond this error")
    hysteresis_off_deg: float = bounded(0.2, 0.0, 20.0, "deg", "valve closes within this error")
    valve_lag_s: float = bounded(0.03, 0.0, 2.0, "s",
                                 "first-order lag of the cylinder's flow after the solenoid "
                                 "switches (spool travel and hose compliance); 0 = instant")

    def cross_check(self) -> list[str]:
        out = []
        if self.hysteresis_off_deg > self.hysteresis_on_deg:
            out.append(f"hysteresis_off_deg: expected <= hysteresis_on_deg "
                       f"{self.hysteresis_on_deg:g} deg, got {self.hysteresis_off_deg:g}")
        if not (self.min_voltage <= self.centre_voltage <= self.max_voltage):
            out.append(f"centre_voltage: expected {self.min_voltage:g}..{self.max_voltage:g} V, "
                       f"got {self.centre_voltage:g}")
        return out


@dataclass(frozen=True)
class DriverConfig(Section):
    """The tractor driven by hand (no auto-steer): set speed and lateral wander.

    The wander's random part is the driver's steering error; heading and position follow from it
    through his corrections (the position is the integral of ``v sin(heading)``, see
    :mod:`ecu.sim.field`), so the path is smooth."""

    speed_kmh: float = bounded(6.0, 0.5, 40.0, "km/h")
    speed_jitter_pct: float = bounded(1.0, 0.0, 20.0, "%", "slow speed variation (1 sigma)")
    wander_cm: float = bounded(3.0, 0.0, 100.0, "cm",
                               "lateral position wander of the hitch point (1 sigma)")
    wander_tau_s: float = bounded(2.0, 0.05, 60.0, "s",
                                  "time over which the driver steers a drift back to his line "
                                  "(the position's first-order pull-back)")
    heading_tau_s: float = bounded(0.5, 0.02, 10.0, "s",
                                   "time over which the driver straightens a heading error (the "
                                   "heading's first-order lag behind his steering)")
    steering_tau_s: float = bounded(0.2, 0.02, 10.0, "s",
                                    "correlation time of the driver's steering error: how long "
                                    "a steering-wheel offset lasts before his hands move it "
                                    "(hand-arm steering bandwidth ~1 Hz)")
    correction_per_min: float = bounded(2.0, 0.0, 60.0, "1/min", "rate of larger corrections")
    correction_cm: float = bounded(8.0, 0.0, 100.0, "cm", "typical size of a correction")
    correction_s: float = bounded(1.5, 0.1, 20.0, "s", "duration of a correction")


@dataclass(frozen=True)
class FieldConfig(Section):
    """The field: straight rows, crop and stage, weeds."""

    row_spacing_cm: float = bounded(76.0, 10.0, 300.0, "cm")
    crop: str = choice("soy", ("soy", "corn"))
    crop_height_cm: float = bounded(8.0, 0.0, 300.0, "cm")
    weeds: str = choice("medium", ("none", "low", "medium", "high"))
    surface: str = choice("seedlings", ("gravel", "asphalt", "turf", "seedlings",
                                    "residue", "pasture"),
                    "ground camera surface")


@dataclass(frozen=True)
class DisturbanceConfig(Section):
    """What a field adds to straight rows and a smooth ride (see :mod:`ecu.sim.disturbance`
    for the physical basis of each).  The amplitudes are those of a typical field (fitted on the
    thesis soy trials); ``difficulty`` scales all of them."""

    difficulty: str = choice("typical", ("gentle", "typical", "hard"),
                             "scales every amplitude below: gentle 0.5, typical 1, hard 1.8 "
                             "(the spread of the thesis's per-trial 95th percentiles)")
    soil_force_cm: float = bounded(1.2, 0.0, 50.0, "cm",
                                   "lateral soil force on the tool-bar as the displacement it "
                                   "causes through the linkage's compliance (rms)")
    soil_wavelength_m: float = bounded(3.0, 0.2, 100.0, "m",
                                       "dominant length of soil patches along the row (texture: "
                                       "~1 m sand, ~3 m loam, ~6 m clay); peak at v / length")
    row_wander_cm: float = bounded(0.3, 0.0, 50.0, "cm",
                                   "seed-drill wander of the row line about straight (rms)")
    plant_offset_cm: float = bounded(0.6, 0.0, 10.0, "cm",
                                     "scatter of the stems about the row line (1 sigma)")
    plant_lean_deg: float = bounded(2.5, 0.0, 45.0, "deg",
                                    "lean of the plants from vertical (1 sigma): the canopy seen "
                                    "from above sits height x tan(lean) beside its stem")
    roll_deg: float = bounded(0.35, 0.0, 10.0, "deg",
                              "tool-bar roll from bounce on rough ground (rms): the row cameras' "
                              "view moves sideways by camera height x roll / cos^2(tilt)")

    def scale(self) -> float:
        """The amplitude factor of :attr:`difficulty`."""
        return DIFFICULTY_SCALE[self.difficulty]


#: amplitude factor of each field-difficulty preset (thesis Table 3.1: per-trial 95th
#: percentiles of 0.6-1.2 cm to 5.4-7.0 cm around stage means of 2.4-3.6 cm)
DIFFICULTY_SCALE = {"gentle": 0.5, "typical": 1.0, "hard": 1.8}


@dataclass(frozen=True)
class RodsConfig(Section):
    """Guiding rods (``row_sensor = "rods"``): a mechanical feeler riding the row, whose
    potentiometer drives the analog hitch controller directly (see :mod:`ecu.sim.rods`)."""

    contact_height_cm: float = bounded(15.0, 0.0, 100.0, "cm",
                                       "height of the rods above the ground: shorter plants pass "
                                       "under them unfelt")
    stiff_height_cm: float = bounded(25.0, 1.0, 200.0, "cm",
                                     "plant height from which a stem deflects the rods without "
                                     "bending (between the two, it bends partly)")
    span_cm: float = bounded(12.0, 1.0, 50.0, "cm",
                             "reach of the rods each side of their centre; full reach = the "
                             "controller's full voltage swing")

    def cross_check(self) -> list[str]:
        if self.stiff_height_cm <= self.contact_height_cm:
            return [f"stiff_height_cm: expected > contact_height_cm "
                    f"{self.contact_height_cm:g} cm, got {self.stiff_height_cm:g}"]
        return []


@dataclass(frozen=True)
class SimConfig(Section):
    """The closed-loop simulator."""

    duration_s: float = bounded(60.0, 0.1, 3600.0, "s")
    seed: int = bounded(1, 0, 2**31 - 1)
    row_fps: float = bounded(25.0, 1.0, 200.0, "Hz", "row camera frame rate")
    ground_fps: float = bounded(25.0, 1.0, 400.0, "Hz", "ground camera frame rate")
    ground_width_px: int = bounded(320, 32, 1920, "px")
    ground_height_px: int = bounded(240, 32, 1080, "px")
    physics_hz: float = bounded(200.0, 10.0, 5000.0, "Hz", "integration rate of the dynamics")
    field: FieldConfig = section(FieldConfig)
    driver: DriverConfig = section(DriverConfig)
    implement: ImplementConfig = section(ImplementConfig)
    analog: AnalogControllerConfig = section(AnalogControllerConfig)
    row_sensor: str = choice("vision", ("vision", "rods"),
                             "what steers the hitch: the ECU's row vision, or guiding rods "
                             "wired to the analog controller (pwm hitch; the ECU still logs "
                             "its vision estimate)")
    truth_noise_cm: float = bounded(0.3, 0.0, 20.0, "cm",
                                    "--vision truth: scatter (1 sigma, white per estimate) "
                                    "added to the true row offset in place of the vision's; "
                                    "the rendered pipeline scatters ~0.9 cm on soy < 10 cm")
    disturbance: DisturbanceConfig = section(DisturbanceConfig)
    rods: RodsConfig = section(RodsConfig)
