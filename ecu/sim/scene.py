"""Synthetic scenes with ground truth: re-exports of the row-camera scenes (and, added by the
ground-camera work, of the ground scenes)."""

from ecu.sim.rowscene import *  # noqa: F401,F403
from ecu.sim.rowscene import __all__ as _row_all

__all__ = list(_row_all)
from ecu.sim.groundscene import SURFACES, THESIS_PROFILE, GroundScene, GroundTruth, Profile, ground_sequence  # noqa: F401,E501
