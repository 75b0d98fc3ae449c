"""rowsight-ecu: an implement ECU with camera row guidance and optical ground speed."""

__version__ = "0.1.0"
