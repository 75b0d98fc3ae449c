"""ISOBUS / J1939 network layer: NAME, address claim, requests, heartbeat, speed messages."""
