"""Vision: pure functions on numpy arrays (plant mask, row offset, ground tracking, calibration)."""
