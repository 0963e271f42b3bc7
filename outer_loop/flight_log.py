"""The outer loop's per-cycle log: one fixed-size record per cycle, written straight to the kernel.

Format: a first line `QBLOG1 {json}\\n` (the column names and the run's
metadata), then one record of float64 per cycle, little-endian. Each record is
one os.write on an unbuffered file, so once write returns the bytes belong to
the kernel: a SIGKILL loses at most the cycle being written. The reader drops
a torn last record.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

MAGIC = b"QBLOG1 "
COLUMNS = ("t_plan", "t_traj", "realtime", "phase",
           "x_hat", "y_hat", "z_hat", "psi_hat", "vx_hat", "vy_hat", "vz_hat", "psidot_hat",
           "x_d", "y_d", "z_d", "psi_d",
           "kind", "c0", "c1", "c2", "c3",
           "pose_age_ms", "pose_seq", "in_out_us", "lateness_us", "failsafe",
           # what was asked of the vehicle (after the clamps; 0 when nothing normalized was sent) and the
           # vehicle's own attitude from ATTITUDE (0 before the first): outer_loop.identify fits these
           "phi_sent", "theta_sent", "climb_sent", "phi_imu", "theta_imu")
COL = {c: i for i, c in enumerate(COLUMNS)}
PHASES = ("wait", "takeoff", "settle", "track", "hold", "land", "done")
# Indexed by outer_loop.cycle's numbers; append only: the log stores the index.
FAILSAFES = ("none", "stale_pose", "pose_lost", "invalid_command", "signal", "telemetry_gap",
             "mode_changed", "disarmed", "param_changed", "planned_land", "foreign_command", "floor_contact")


class FlightLogWriter:
    """Opening it (the header written) raises OSError: before arming, a log that cannot be written is a
    refusal. Once flying, a record that cannot be written (a full disk, a dead device) never stops the
    flight: the log stops there (what was written stays readable), on_failure(message) is called once and
    every later record is counted in `dropped`."""

    def __init__(self, path: str | Path, meta: dict, on_failure=lambda message: None):
        self.path = Path(path)
        self.on_failure = on_failure
        self.failed: str | None = None
        self.dropped = 0
        self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            _write_all(self.fd, MAGIC + json.dumps({"columns": COLUMNS, **meta}).encode() + b"\n")
        except OSError:
            os.close(self.fd)
            raise
        self.row = np.zeros(len(COLUMNS))
        self.records = 0

    def write(self) -> None:
        if self.failed is not None:
            self.dropped += 1
            return
        try:
            _write_all(self.fd, self.row.tobytes())
        except OSError as e:
            self.failed = f"{self.path}: {e.strerror or e} after {self.records} records"
            self.dropped += 1
            self.on_failure(f"log write failed ({self.failed}); flying on without it")
            return
        self.records += 1

    def close(self) -> None:
        """Idempotent (a killed run's harness closes it again)."""
        if self.fd < 0:
            return
        try:
            os.fsync(self.fd)
        except OSError:
            pass   # a device that cannot sync (a full disk, /dev/full): what the kernel has is what there is
        os.close(self.fd)
        self.fd = -1


def _write_all(fd: int, data: bytes) -> None:
    """One os.write; a short one (a nearly full disk) is a failure, not a torn record left to retry."""
    if os.write(fd, data) != len(data):
        raise OSError(f"short write to fd {fd}")


def read_log(path: str | Path) -> tuple[dict, np.ndarray]:
    """(metadata, records (n, len(columns))) of a log, a torn last record dropped."""
    data = Path(path).read_bytes()
    if not data.startswith(MAGIC):
        raise ValueError(f"{path}: not an outer-loop log (no {MAGIC!r} header)")
    nl = data.index(b"\n")
    meta = json.loads(data[len(MAGIC):nl])
    width = len(meta["columns"]) * 8
    body = data[nl + 1:]
    n = len(body) // width
    return meta, np.frombuffer(body[:n * width], dtype="<f8").reshape(n, len(meta["columns"]))


class LogTail:
    """The newest whole record of a log another process is writing (live-experiment's progress line): the
    header read once, then only the last record's bytes each call. None until the header is there."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.header_end: int | None = None
        self.width = 0

    def last(self) -> np.ndarray | None:
        try:
            with open(self.path, "rb") as f:
                if self.header_end is None:
                    head = f.read(1 << 16)
                    if not head.startswith(MAGIC) or b"\n" not in head:
                        return None
                    nl = head.index(b"\n")
                    self.width = len(json.loads(head[len(MAGIC):nl])["columns"]) * 8
                    self.header_end = nl + 1
                n = (os.fstat(f.fileno()).st_size - self.header_end) // self.width
                if n <= 0:
                    return None
                f.seek(self.header_end + (n - 1) * self.width)
                data = f.read(self.width)
        except (OSError, ValueError):
            return None   # not there yet, or gone: the progress line waits
        return np.frombuffer(data, dtype="<f8") if len(data) == self.width else None
