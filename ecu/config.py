"""The ECU's whole configuration: one TOML file, one typed tree of checked sections.

Load with :func:`load_config`; every problem in the file is reported at once, each naming the
field, the value and the allowed range.  Each subsystem owns its section's dataclass.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ecu.configlib import Section, section
from ecu.control.config import HitchConfig
from ecu.isobus.config import IsobusConfig
from ecu.sim.config import SimConfig
from ecu.ui.config import UiConfig
from ecu.vision.config import OrientationConfig, PlantConfig, RowConfig
from ecu.vision.ground_config import GroundConfig


@dataclass(frozen=True)
class EcuConfig(Section):
    """Top level of `ecu --config FILE`."""

    plants: PlantConfig = section(PlantConfig)
    rows: RowConfig = section(RowConfig)
    orientation: OrientationConfig = section(OrientationConfig)
    ground: GroundConfig = section(GroundConfig)
    isobus: IsobusConfig = section(IsobusConfig)
    hitch: HitchConfig = section(HitchConfig)
    sim: SimConfig = section(SimConfig)
    ui: UiConfig = section(UiConfig)


def load_config(path: str | Path | None) -> EcuConfig:
    """Load ``path`` (TOML), or the embedded defaults when ``path`` is None."""
    if path is None:
        return EcuConfig()
    return EcuConfig.from_toml(path)
