"""The ``[ui]`` config section: where the operator UI listens and how much it sends."""

from __future__ import annotations

from dataclasses import dataclass

from ecu.configlib import Section, bounded, flag, text


@dataclass(frozen=True)
class UiConfig(Section):
    """Operator web UI (``ecu run --ui`` / ``ecu simulate --ui``)."""

    enabled: bool = flag(False, "serve the UI (the same as --ui)")
    bind: str = text("127.0.0.1:8080", "HOST:PORT to listen on (0.0.0.0:8080 = the implement "
                     "network; port 0 = any free port)")
    token_file: str = text("", "tuning token file ('' = ui-token next to the config file, or "
                           "in the working directory without one); created with mode 0600")
    jpeg_fps: float = bounded(5.0, 0.2, 5.0, "Hz", "camera views encoded at most this often")
    jpeg_width_px: int = bounded(320, 80, 1280, "px", "width of an encoded camera view "
                                 "(a client may ask for less)")
    jpeg_quality: int = bounded(70, 20, 95, "", "JPEG quality of the camera views")
    snapshot_hz: float = bounded(10.0, 1.0, 20.0, "Hz", "state snapshots published per second")
    history_s: float = bounded(60.0, 10.0, 600.0, "s", "plot history kept and sent")
    max_body_bytes: int = bounded(16384, 256, 1_048_576, "B", "largest request body accepted")
    auth_failures_per_min: int = bounded(5, 1, 100, "", "failed tokens from one address per "
                                         "minute before it gets 429 Too Many Requests")


def parse_bind(bind: str) -> tuple[str, int]:
    """``"HOST:PORT"`` -> (host, port); raises :class:`~ecu.errors.ConfigError` naming it."""
    from ecu.errors import ConfigError

    host, sep, port = bind.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ConfigError(f"ui.bind: expected HOST:PORT with PORT 0..65535, got {bind!r}")
    return host.strip("[]"), int(port)
