"""The operator web UI the ECU serves (``ecu run --ui``, ``ecu simulate --ui --realtime``).

The UI reads, the runtime decides: :mod:`ecu.ui.bridge` is the only contact between the two.
The runtime publishes bounded, latest-wins snapshots into a :class:`~ecu.ui.bridge.UiBridge`
between its steps and applies the validated change requests the UI queued there;
:mod:`ecu.ui.server` serves HTTP / WebSocket from its own thread and event loop and never calls
a part of the ECU directly.  :mod:`ecu.ui.frames` JPEG-encodes camera views in a thread of its
own, at a bounded rate.
"""
