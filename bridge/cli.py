"""Command-line values, checked before anything connects: the one validation layer of every program.

Each function here is an argparse `type=`: it turns the text into a value or
raises ArgumentTypeError with what was expected, so argparse prints
"PROG: error: argument --flag: <why>" and exits 2 before the program opens a
socket, a session or a file. Numbers are finite and inside a stated range
(NaN compares false with everything, so a range check alone would let it
through); output files must be creatable where they are asked for; Zenoh
keys a program publishes or subscribes on are literal (no wildcards).
"""
from __future__ import annotations

import argparse
import math
import os
import re
import sys
from pathlib import Path

Err = argparse.ArgumentTypeError


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise Err(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise Err(f"{text!r} is not a finite number")
    return value


def number(lo: float = -math.inf, hi: float = math.inf, *, above: bool = False):
    """A finite float in [lo, hi] ((lo, hi] with above=True)."""
    def parse(text: str) -> float:
        v = _float(text)
        if (v <= lo if above else v < lo) or v > hi:
            raise Err(f"{v:g} is outside {'(' if above else '['}{lo:g}, {hi:g}]")
        return v
    return parse


def integer(lo: int, hi: int):
    """An integer in [lo, hi]."""
    def parse(text: str) -> int:
        try:
            v = int(text, 0)
        except ValueError:
            raise Err(f"{text!r} is not an integer") from None
        if not lo <= v <= hi:
            raise Err(f"{v} is outside [{lo}, {hi}]")
        return v
    return parse


def numbers(n: int, what: str, lo: float = -math.inf, hi: float = math.inf):
    """n comma-separated finite numbers, each in [lo, hi]."""
    def parse(text: str) -> tuple[float, ...]:
        parts = text.split(",")
        if len(parts) != n:
            raise Err(f"{what}: expected {n} comma-separated numbers, got {text!r}")
        values = tuple(_float(p.strip()) for p in parts)
        for v in values:
            if not lo <= v <= hi:
                raise Err(f"{what}: {v:g} is outside [{lo:g}, {hi:g}]")
        return values
    return parse


def port(text: str) -> int:
    return integer(1, 65535)(text)


def host_port(text: str) -> tuple[str, int]:
    """HOST:PORT (an IPv4 address or a name)."""
    host, sep, p = text.rpartition(":")
    if not sep or not host or not re.fullmatch(r"[A-Za-z0-9.\-]+", host):
        raise Err(f"{text!r}: expected HOST:PORT")
    return host, port(p)


def ipv4(text: str) -> str:
    """A dotted IPv4 address."""
    import ipaddress

    try:
        return str(ipaddress.IPv4Address(text))
    except ValueError:
        raise Err(f"{text!r} is not an IPv4 address") from None


_MAVLINK_KINDS = ("tcp", "tcpin", "udp", "udpin", "udpout", "udpbcast")


def geodetic_origin(text: str) -> tuple[float, float, float]:
    """LAT,LON,ALT: degrees, degrees, metres above mean sea level."""
    lat, lon, alt = numbers(3, "origin")(text)
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and -1000.0 <= alt <= 10000.0):
        raise Err(f"{text!r}: latitude in [-90, 90], longitude in [-180, 180], altitude in [-1000, 10000] m")
    return lat, lon, alt


def mavlink_url(text: str) -> str:
    """A pymavlink connection string: KIND:HOST:PORT, or a serial device /dev/...[,BAUD]."""
    if text.startswith("/dev/"):
        dev, _, baud = text.partition(",")
        if baud:
            integer(50, 10_000_000)(baud)
        return text
    kind, sep, rest = text.partition(":")
    if kind not in _MAVLINK_KINDS or not sep:
        raise Err(f"{text!r}: expected KIND:HOST:PORT with KIND one of {', '.join(_MAVLINK_KINDS)}, or /dev/...")
    host_port(rest)
    return text


_ENDPOINT = re.compile(r"(tcp|udp|tls|quic)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):(\d+)(#.*)?")


def zenoh_endpoint(text: str) -> str:
    """A Zenoh locator PROTO/HOST:PORT (tcp, udp, tls, quic), optionally with #config."""
    m = _ENDPOINT.fullmatch(text)
    if m is None:
        raise Err(f"{text!r}: expected a Zenoh endpoint PROTO/HOST:PORT (tcp, udp, tls, quic)")
    port(m.group(3))
    return text


def key_expr(text: str) -> str:
    """A literal Zenoh key (no wildcards): what one publisher puts on and one subscriber reads."""
    chunks = text.split("/")
    if not text or any(not c for c in chunks) or any(c in ("*", "**") or "$*" in c for c in chunks) \
            or any(ch in text for ch in "#?"):
        raise Err(f"{text!r}: expected a literal key a/b/c (no wildcards, no empty chunks)")
    return text


def key_chunk(text: str) -> str:
    """A vehicle id or key prefix, as bridge.keys allows them (letters, digits, '_', '-'; '/' between chunks)."""
    from bridge.keys import _check

    try:
        return _check(text, "name")
    except ValueError as e:
        raise Err(str(e)) from None


def in_file(text: str) -> str:
    """A file that exists and can be read."""
    p = Path(text)
    if not p.is_file() or not os.access(p, os.R_OK):
        raise Err(f"{text}: no such readable file")
    return text


def out_file(text: str) -> str:
    """A file that can be created (or overwritten) where it is asked for."""
    p = Path(text)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise Err(f"{text}: is a directory")
    if not parent.is_dir():
        raise Err(f"{text}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise Err(f"{text}: not writable")
    return text


class MissingExtra(ImportError):
    """A program's optional dependency is not installed (pyproject.toml's extras); the message says which."""


# What a program's set-up raises for a bad file, endpoint or peer (ConfigError, LinkUrlError and
# ZenohSetupError are ValueErrors; a port in use or a missing file is an OSError), or a missing extra.
SETUP_ERRORS = (ValueError, OSError, MissingExtra)


def start(prog: str, build):
    """build() the program's object; a set-up error becomes a one-line message and exit 2, not a traceback."""
    try:
        return build()
    except SETUP_ERRORS as e:
        print(f"{prog}: {e}", file=sys.stderr)
        raise SystemExit(2) from None
