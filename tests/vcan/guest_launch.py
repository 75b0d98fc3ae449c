"""Process launcher for the in-VM scenario scripts (guest_*.py), run *inside* the vcan guest.

Python in the guest is 15-20x slower than on the host: one `ecu` CLI start costs ~12 s there
(numpy, cv2, cantools, python-can imports over 9p).  So the scenario script imports everything
once and *forks* each node: every node is a separate OS process with its own sockets on vcan0
(the buses are opened after the fork), running the real CLI entry point ``ecu.cli.main(argv)``
(or a function, for the python-can-j1939 node) with stdout/stderr in files of the output
directory.  External programs (candump) are exec'd.  Each child can be signalled (SIGTERM,
SIGINT, SIGKILL) like any process.

The orchestrator records what it did and when (wall-clock seconds, the same clock as candump's
timestamps) in ``timeline.json``; the host-side test reads the logs and makes the assertions.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # no BLAS thread pool to fork across
os.environ.setdefault("OMP_NUM_THREADS", "1")

CHANNEL = os.environ.get("VCAN_CHANNEL", "vcan0")


def preimport() -> None:
    """Import what the nodes need before forking (the slow part in the guest)."""
    import can.interfaces.socketcan  # noqa: F401
    import canopen  # noqa: F401
    import j1939  # noqa: F401

    import ecu.cli

    ecu.cli.build_parser()  # imports every command module
    import ecu.control.canopen_valve  # noqa: F401
    import ecu.control.j1939_hitch  # noqa: F401
    import ecu.control.pid  # noqa: F401
    import ecu.isobus.runner  # noqa: F401
    import ecu.runtime  # noqa: F401
    import ecu.sim.hitch_j1939  # noqa: F401
    import ecu.sim.simulator  # noqa: F401
    import ecu.sim.tractor  # noqa: F401
    import ecu.sim.valve_canopen  # noqa: F401
    import ecu.vision.rows  # noqa: F401
    from ecu import dbc

    dbc.load("isobus")
    dbc.load("hitch")


class Proc:
    """One child process (forked or exec'd)."""

    def __init__(self, name: str, pid: int, popen: subprocess.Popen | None = None) -> None:
        self.name, self.pid, self.popen = name, pid, popen
        self.rc: int | None = None

    def send_signal(self, sig: int) -> None:
        if self.rc is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def poll(self) -> int | None:
        if self.rc is None:
            if self.popen is not None:
                self.rc = self.popen.poll()
            else:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
                if pid:
                    self.rc = os.waitstatus_to_exitcode(status)
        return self.rc

    def wait(self, timeout: float) -> int | None:
        end = time.monotonic() + timeout
        while self.poll() is None and time.monotonic() < end:
            time.sleep(0.02)
        return self.rc

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        """Signal, wait, and SIGKILL when it does not exit in ``timeout``."""
        self.send_signal(sig)
        if self.wait(timeout) is None:
            self.send_signal(signal.SIGKILL)
            self.wait(5.0)
        return self.rc  # type: ignore[return-value]


class Launcher:
    """Starts the nodes of one scenario and keeps its timeline."""

    def __init__(self, outdir: str | Path) -> None:
        self.out = Path(outdir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.procs: list[Proc] = []
        self.timeline: list[dict[str, Any]] = []

    def mark(self, event: str, **fields: Any) -> None:
        rec = {"wall": time.time(), "mono": time.monotonic(), "event": event, **fields}
        self.timeline.append(rec)
        self.save()

    def save(self) -> None:
        (self.out / "timeline.json").write_text(json.dumps(self.timeline, indent=1))

    def _fork(self, name: str, body: Callable[[], int]) -> Proc:
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # child
            code = 1
            try:
                out = os.open(self.out / f"{name}.out", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
                err = os.open(self.out / f"{name}.err", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
                os.dup2(out, 1)
                os.dup2(err, 2)
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                signal.signal(signal.SIGINT, signal.default_int_handler)
                random.seed()
                code = int(body() or 0)
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else 1
            except BaseException:
                traceback.print_exc()
                code = 1
            finally:
                try:
                    sys.stdout.flush()
                    sys.stderr.flush()
                finally:
                    os._exit(code)
        p = Proc(name, pid)
        self.procs.append(p)
        self.mark("start", proc=name, pid=pid)
        return p

    def ecu(self, name: str, argv: list[str]) -> Proc:
        """A child running ``ecu <argv>`` (the real CLI entry point)."""
        def body() -> int:
            import ecu.cli

            return ecu.cli.main(argv)
        p = self._fork(name, body)
        self.timeline[-1]["argv"] = ["ecu", *argv]
        self.save()
        return p

    def call(self, name: str, fn: Callable[..., int], *args: Any) -> Proc:
        """A child running ``fn(*args)``."""
        return self._fork(name, lambda: fn(*args))

    def exec(self, name: str, argv: list[str]) -> Proc:
        """An external program, stdout/stderr to files."""
        out = open(self.out / f"{name}.out", "wb")
        err = open(self.out / f"{name}.err", "wb")
        pop = subprocess.Popen(argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL)
        out.close()
        err.close()
        p = Proc(name, pop.pid, pop)
        self.procs.append(p)
        self.mark("start", proc=name, pid=pop.pid, argv=argv)
        return p

    def candump(self, name: str = "candump") -> Proc:
        """``candump -L`` of the whole bus; waits until its socket is open."""
        p = self.exec(name, ["candump", "-L", CHANNEL])
        time.sleep(0.5)  # candump opens its socket in a few ms; keep a margin under load
        return p

    def stop(self, p: Proc, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int:
        self.mark("signal", proc=p.name, sig=signal.Signals(sig).name)
        rc = p.stop(sig, timeout)
        self.mark("exit", proc=p.name, rc=rc)
        return rc

    def wait(self, p: Proc, timeout: float) -> int | None:
        rc = p.wait(timeout)
        if rc is None:
            return self.stop(p)
        self.mark("exit", proc=p.name, rc=rc)
        return rc

    def cleanup(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                self.stop(p, signal.SIGKILL, 5.0)
        self.save()


def sleep_until(mono: float) -> None:
    d = mono - time.monotonic()
    if d > 0:
        time.sleep(d)


def clock_probe(period_s: float = 0.05) -> int:
    """Child body: how late the guest wakes a sleeping process (scheduling starvation).

    Sleeps ``period_s`` in a loop until SIGTERM, then prints one JSON object: the wake-up
    delays' quantiles (s) and the time span.  The host-side tests relax nothing on it: they
    *skip timing assertions* (with these numbers) when the guest could not keep real time,
    e.g. on a host whose CPUs are taken by other work.  (Diagnostics only: the tests print
    it next to timing failures.)
    """
    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *a: stop.update(flag=True))
    late: list[float] = []
    t_start = time.time()
    while not stop["flag"]:
        t = time.monotonic()
        time.sleep(period_s)
        late.append(max(0.0, time.monotonic() - t - period_s))
    s = sorted(late) or [0.0]
    q = lambda p: s[min(len(s) - 1, int(p * (len(s) - 1)))]  # noqa: E731
    print(json.dumps({"n": len(late), "period_s": period_s, "p50": q(0.5), "p90": q(0.9),
                      "p99": q(0.99), "max": s[-1], "from": t_start, "to": time.time()}))
    return 0
