"""A live view for Foxglove, kept off the real-time loops: records go down a pipe to a helper process.

The loop's side (LiveFeed) is one non-blocking os.write of a fixed-size record every few cycles:
a record is far below PIPE_BUF, so the kernel takes it whole or not at all, and a full pipe (a
viewer, or the helper, that cannot keep up) drops the record and counts it. No thread, no lock
and no Python object of the loop's is shared with the viewer: a slow, absent or dead viewer
costs the loop that one system call. The helper (serve(), run as `python -m <module>`) reads
the records from its stdin and logs them to foxglove-sdk's WebSocket server, which Foxglove
connects to (ws://127.0.0.1:PORT by default; Open connection > Foxglove WebSocket).

Wire on the pipe: one header line of JSON ({"columns": [...], ...}: what the records hold), then
records of len(columns) float64, little-endian, as outer_loop.flight_log writes them.
"""
from __future__ import annotations

import argparse
import fcntl
import json
import os
import subprocess
import sys

import numpy as np

READY = "foxglove live view on "   # the helper's first line on stdout, then its ws:// URL
START_TIMEOUT_S = 60.0   # the helper's imports (numpy, the SDK, the compiled frames) on a cold, busy machine


def nanoseconds(t_s: float) -> int:
    """A flight clock's seconds as the integer nanoseconds MCAP and Foxglove index messages by."""
    return int(round(t_s * 1e9))


def foxglove_timestamp(t_s: float):
    """The same instant as a foxglove Timestamp (seconds and nanoseconds)."""
    from foxglove.messages import Timestamp

    return Timestamp(*divmod(nanoseconds(t_s), 1_000_000_000))


class LiveViewError(OSError):
    """The helper could not start (before arming: a refusal, as for the flight log)."""


class LiveFeed:
    """The loop's end: start(), then offer(row) each cycle, close() at the end. Never raises once started."""

    def __init__(self, module: str, header: dict, host: str, port: int, every: int = 1, on_failure=None):
        import importlib.util

        if importlib.util.find_spec("foxglove") is None:
            raise LiveViewError("--foxglove needs the [view] extra (foxglove-sdk): pip install 'qball-sitl[view]' "
                                "(in a checkout: .venv/bin/pip install -e '.[view]')")
        self.every = max(1, int(every))
        self.on_failure = on_failure or (lambda message: None)
        self.counts = {"offered": 0, "sent": 0, "dropped_full": 0, "dropped_dead": 0}
        self.failed: str | None = None
        self._n = 0
        self.proc = subprocess.Popen([sys.executable, "-m", module, "--host", host, "--port", str(port)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            self.proc.stdin.write(json.dumps(header).encode() + b"\n")
            self.proc.stdin.flush()
            line = _readline(self.proc, START_TIMEOUT_S)
        except (OSError, TimeoutError) as e:
            self._kill()
            raise LiveViewError(f"the live view did not start: {e}") from None
        if not line.startswith(READY):
            err = self._kill()
            raise LiveViewError(f"the live view did not start: {(line + err).strip() or 'it exited'}")
        self.url = line[len(READY):].strip()
        self.fd = self.proc.stdin.fileno()
        fcntl.fcntl(self.fd, fcntl.F_SETFL, fcntl.fcntl(self.fd, fcntl.F_GETFL) | os.O_NONBLOCK)

    def offer(self, row: np.ndarray) -> None:
        """The hot path: every `every`-th record down the pipe, or counted as dropped."""
        self._n += 1
        if self._n % self.every:
            return
        self.counts["offered"] += 1
        if self.failed is not None:
            self.counts["dropped_dead"] += 1
            return
        try:
            os.write(self.fd, row.tobytes())
            self.counts["sent"] += 1
        except BlockingIOError:
            self.counts["dropped_full"] += 1
        except OSError as e:   # BrokenPipeError: the helper died; the flight goes on without its view
            self.failed = str(e)
            self.counts["dropped_dead"] += 1
            self.on_failure(f"live view lost ({e}); flying on without it")

    def close(self, timeout_s: float = 5.0) -> dict:
        """End of input for the helper, which then exits; killed if it does not. Idempotent."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self._kill()
        return dict(self.counts)

    def _kill(self) -> str:
        self.proc.kill()
        try:
            _, err = self.proc.communicate(timeout=5)
        except (subprocess.TimeoutExpired, ValueError, OSError):
            err = b""
        return (err or b"").decode(errors="replace")


def _readline(proc: subprocess.Popen, timeout_s: float) -> str:
    """The helper's first stdout line, or TimeoutError (a helper that hangs never holds up a refusal)."""
    import selectors

    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        if not sel.select(timeout_s):
            raise TimeoutError(f"no answer in {timeout_s:g} s")
    return proc.stdout.readline().decode(errors="replace")


def add_foxglove_args(ap: argparse.ArgumentParser, what: str) -> None:
    from bridge import cli

    ap.add_argument("--foxglove", metavar="PORT", type=cli.integer(0, 65535),
                    help=f"serve {what} live to Foxglove on this WebSocket port (0: any free one; off unless "
                         "given), from a helper process the loop only writes to")
    ap.add_argument("--foxglove-host", default="127.0.0.1",
                    help="the address the live view listens on (default loopback; another interface's address "
                         "exposes it to that network)")


def serve(handler_factory, argv=None) -> int:
    """The helper's main: the SDK's WebSocket server, and each record from stdin to handler(row) until EOF.
    handler_factory(header, context) -> handler."""
    import foxglove

    ap = argparse.ArgumentParser(description="the helper of a --foxglove live view (started by the loop)")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8765)
    args = ap.parse_args(argv)
    stdin = sys.stdin.buffer
    header = json.loads(stdin.readline())
    width = len(header["columns"]) * 8
    ctx = foxglove.Context()
    server = foxglove.start_server(name=header.get("name", "qball-sitl"), host=args.host, port=args.port,
                                   context=ctx)
    handler = handler_factory(header, ctx)
    print(f"{READY}ws://{args.host}:{server.port}", flush=True)
    bad = 0
    try:
        while len(data := stdin.read(width)) == width:
            row = np.frombuffer(data, dtype="<f8")
            if not np.isfinite(row).all():
                bad += 1   # counted, never shown as a pose at the origin
                continue
            handler(row)
    finally:
        server.stop()
    if bad:
        print(f"live view: {bad} records with non-finite values not shown", file=sys.stderr)
    return 0
