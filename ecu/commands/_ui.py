"""The ``--ui`` / ``--ui-bind`` options of `ecu run` and `ecu simulate` and starting the UI."""

from __future__ import annotations

import argparse
import sys
from typing import Any


def add_ui_options(p: argparse.ArgumentParser) -> None:
    """Add ``--ui`` and ``--ui-bind HOST:PORT`` (the config's ``[ui]`` sets the defaults)."""
    p.add_argument("--ui", action="store_true", default=None,
                   help="serve the operator web UI (also ui.enabled in the config)")
    p.add_argument("--ui-bind", metavar="HOST:PORT", default=None,
                   help="where the UI listens (default ui.bind, 127.0.0.1:8080; "
                        "0.0.0.0:8080 = the implement network; port 0 = any free port)")


def ui_wanted(args: argparse.Namespace, cfg: Any) -> bool:
    return bool(args.ui or args.ui_bind or cfg.ui.enabled)


def start_ui(args: argparse.Namespace, cfg: Any) -> tuple[Any, Any]:
    """Start the UI for a runtime that will run with ``cfg``: returns (bridge, server).  The
    token is printed once, when it is generated (with a QR code of the page URL and token)."""
    from ecu.ui.auth import load_or_create_token, qr_text, token_path
    from ecu.ui.bridge import UiBridge
    from ecu.ui.server import UiServer

    config_path = getattr(args, "config", None)
    path = token_path(cfg.ui.token_file, config_path)
    token, created = load_or_create_token(path)
    bridge = UiBridge(cfg, history_s=cfg.ui.history_s, snapshot_hz=cfg.ui.snapshot_hz)
    server = UiServer(bridge, cfg.ui, token, config_path=config_path, bind=args.ui_bind)
    url = server.start()
    print(f"UI: {url}", flush=True)
    if created:
        print(f"UI token (saved with mode 0600 in {path}; shown only now): {token}", flush=True)
        qr = qr_text(f"{url}#token={token}")
        if qr:
            print(qr, file=sys.stderr, flush=True)
    else:
        print(f"UI token: in {path}", flush=True)
    return bridge, server
