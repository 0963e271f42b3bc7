"""MAVLink 2 message signing: one key file for every program that commands a vehicle or is commanded.

With a key, a link signs every frame it sends and accepts only frames signed
with the same key, newer than the last one seen on their stream (link id,
system, component; a vehicle's table spans its connections and, in its state
file, its restarts: SigningStreams): an unsigned frame, a bad signature or a
replay is refused (pymavlink raises, the parser returns BAD_DATA "Invalid signature",
the link layer counts it). ArduPilot's exception is kept: RADIO_STATUS and
RADIO, which a SiK telemetry radio injects unsigned, are accepted unsigned.

The key file holds either the 32-byte key as 64 hex digits, or a passphrase
whose SHA-256 is the key (as MAVProxy's `signing setup PASSPHRASE` and
ArduPilot's ground stations derive it). It should be readable by its owner
only; a file others can read is refused.

pymavlink's own check records a stream's timestamp before it compares the
signature, so one forged frame with a timestamp far ahead would lock that
stream out (every genuine frame after it looks like a replay); the check
installed here compares the signature first, as the MAVLink C library does.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import stat
import time
import types
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.config import ConfigError

SIGNING_EPOCH_S = 1420070400   # 2015-01-01 UTC: signing timestamps count 10 us from here
NEW_STREAM_MAX_AGE = 6_000_000  # a new stream's first frame may be at most 60 s behind our clock (10 us units)
UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})

# Link ids, one per program, so each program's frames are a stream of their own.
LINK_IDS = {"sitl": 0, "outer-loop": 1, "vision-forwarder": 2, "telemetry-bridge": 3}


def load_key(path: str | Path) -> bytes:
    p = Path(path)
    try:
        mode = p.stat().st_mode
        text = p.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        raise ConfigError(f"{p}: signing key file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p}: signing key file cannot be read: {e}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"{p}: signing key file is readable by others (chmod 600 it)")
    if not text:
        raise ConfigError(f"{p}: signing key file is empty")
    if len(text) == 64 and all(c in "0123456789abcdefABCDEF" for c in text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode("utf-8")).digest()


def now_timestamp() -> int:
    return int(max(0.0, time.time() - SIGNING_EPOCH_S) * 1e5)


def _allow_unsigned(mav, msg_id: int) -> bool:
    return msg_id in UNSIGNED_ALLOWED


class SigningStreams:
    """The newest timestamp accepted on each signed stream (link id, system, component), as the MAVLink C
    library keeps it: a frame not newer than its stream's newest is a replay. A vehicle keeps one table for
    all its connections (a replay on a fresh connection is still a replay) and, given `path`, across
    restarts, as ArduPilot stores its signing timestamp: after a restart a stream it has never seen must
    start newer than everything accepted before it (a frame recorded before the restart is not), and the
    table is written at once when a stream is added and at most every SAVE_PERIOD_S otherwise (a crash
    loses at most that much: frames of a known stream from the last period before it). A client's parser
    keeps a table of its own, in memory."""

    SAVE_PERIOD_S = 1.0

    def __init__(self, path: str | Path | None = None):
        self.path = None if path is None else Path(path)
        self.last: dict[tuple[int, int, int], int] = {}
        self.newest = 0               # the newest timestamp accepted on any stream
        self.restored_newest = 0      # ... before the restart (the file's)
        self.refused = {"replay": 0, "too_old": 0, "before_restart": 0}
        self.save_errors = 0
        self._dirty, self._added, self._next_save = False, False, 0.0
        if self.path is not None and self.path.exists():
            self._load()

    def _load(self) -> None:
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            self.last = {(int(k[0]), int(k[1]), int(k[2])): int(v) for k, v in data["streams"]}
            self.newest = self.restored_newest = int(data["newest"])
        except (OSError, ValueError, KeyError, TypeError, IndexError) as e:
            raise ConfigError(f"{self.path}: signing state cannot be read ({e}); remove it to start afresh "
                              "(every stream is then new, as on a first boot)") from None

    def accept(self, key: tuple[int, int, int], timestamp: int, vehicle_timestamp: int = 0) -> bool:
        """Whether a frame of stream `key` stamped `timestamp` is new; vehicle_timestamp: the parser's own
        signing clock (the newest of its clock and what it has seen), beside this host's clock now."""
        last = self.last.get(key)
        if last is not None:
            if timestamp <= last:
                self.refused["replay"] += 1
                return False
        elif timestamp <= self.restored_newest:
            self.refused["before_restart"] += 1
            return False
        elif timestamp + NEW_STREAM_MAX_AGE < max(self.newest, vehicle_timestamp, now_timestamp()):
            self.refused["too_old"] += 1   # a new stream that starts more than a minute in the past
            return False
        else:
            self._added = True
        self.last[key] = timestamp
        self.newest = max(self.newest, timestamp)
        self._dirty = True
        return True

    def save_if_due(self, now_s: float) -> None:
        """Write the table if a stream was added, or if it changed and SAVE_PERIOD_S has passed; an error is
        counted and raised (OSError) for the caller to report: the link goes on, from memory."""
        if self.path is None or not self._dirty or (not self._added and now_s < self._next_save):
            return
        self._next_save = now_s + self.SAVE_PERIOD_S
        self._dirty = self._added = False
        tmp = self.path.with_name(self.path.name + ".tmp")
        data = json.dumps({"newest": self.newest, "streams": [[list(k), v] for k, v in self.last.items()]})
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(fd, data.encode())
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
        except OSError:
            self.save_errors += 1
            self._dirty = True
            raise


def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """The signature first, then the stream's timestamp (see the module's note), against the parser's
    SigningStreams (a vehicle's, shared by its connections, or the parser's own)."""
    digest = hashlib.sha256(self.signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
    if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
        return False
    link_id = msgbuf[-13]
    tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
    timestamp = tlow + (thigh << 32)
    if not self.signing_streams.accept((link_id, src_system, src_component), timestamp, self.signing.timestamp):
        return False
    self.signing.timestamp = max(self.signing.timestamp, timestamp)
    return True


def sign(mav: mavlink.MAVLink, key: bytes, link_id: int, streams: SigningStreams | None = None) -> None:
    """Sign what this parser/packer sends and refuse what it receives unsigned, badly signed or replayed
    (judged against `streams`, the vehicle's table; None: a table of this parser's own)."""
    mav.signing_streams = streams if streams is not None else SigningStreams()
    s = mav.signing
    s.secret_key = key
    s.link_id = link_id
    s.sign_outgoing = True
    s.timestamp = now_timestamp()
    s.allow_unsigned_callback = _allow_unsigned
    mav.check_signature = types.MethodType(_check_signature, mav)


def key_from_args(args) -> bytes | None:
    """The key of a program's --signing-key flag (None: signing off); a bad file is a ConfigError."""
    return None if args.signing_key is None else load_key(args.signing_key)


def sign_connection(conn, key: bytes, link_id: int) -> None:
    """The same for a pymavlink mavutil connection."""
    sign(conn.mav, key, link_id)


def counters(mav: mavlink.MAVLink) -> dict:
    s = mav.signing
    return {"good": s.goodsig_count, "bad": s.badsig_count, "unsigned_accepted": s.unsigned_count,
            "refused": s.reject_count}


def state_path_for(key_path: str | Path) -> Path:
    """Where a vehicle keeps its signing state by default: beside its key (the two belong together)."""
    p = Path(key_path)
    return p.with_name(p.name + ".streams.json")


def key_file_arg(ap, prog: str) -> None:
    """The --signing-key flag, the same for every program."""
    ap.add_argument("--signing-key", metavar="FILE",
                    help="MAVLink 2 signing: sign every frame sent and refuse every frame received that is not signed "
                         "with this key (64 hex digits, or a passphrase hashed with SHA-256 as MAVProxy does; mode 600)"
                         f"; {prog} uses link id {LINK_IDS.get(prog, 0)}")
