"""Zenoh sessions from command-line flags, loopback and no multicast unless asked.

Zenoh's own defaults listen on every interface and scout by multicast; on a lab
network that finds (and talks to) whatever else is running. Every program here
builds its config through `zenoh_config`: multicast scouting is off, and the
endpoints are exactly the ones given (default: listen on 127.0.0.1). A config
file (`--zenoh-config`, JSON5) is loaded first; explicit flags then override
it, and multicast stays off unless that file turns it on deliberately. With
a file, what the flags leave unsaid (the mode, the endpoints) is the file's:
a lab's generated client configs (bridge.lab.zenoh_lab) carry their router's
endpoint, mode, credentials and CA.
"""
from __future__ import annotations

import argparse
import ipaddress
import json
import re
from dataclasses import dataclass, field

from bridge import cli

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class ZenohFlags:
    mode: str | None = None        # None: the config file's, else peer
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    extra: dict = field(default_factory=dict)  # dotted-key -> JSON value, for tests and tools


def add_zenoh_args(ap: argparse.ArgumentParser, default_listen: tuple[str, ...] = (DEFAULT_LISTEN,)) -> None:
    g = ap.add_argument_group("zenoh")
    g.add_argument("--zenoh-mode", choices=("peer", "client", "router"),
                   help="default: the config file's, else peer")
    g.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT", type=cli.zenoh_endpoint,
                   help=f"endpoint to listen on, repeatable (default: the config file's, else "
                        f"{' '.join(default_listen) or 'none'})")
    g.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT", type=cli.zenoh_endpoint,
                   help="endpoint to connect to, repeatable")
    g.add_argument("--zenoh-config", metavar="FILE", type=cli.in_file, help="a zenoh JSON5 config file, applied first")
    ap.set_defaults(_zenoh_default_listen=default_listen)


def flags_from_args(args: argparse.Namespace) -> ZenohFlags:
    if args.zenoh_listen is not None:
        listen = args.zenoh_listen
    else:
        listen = () if args.zenoh_config else args._zenoh_default_listen
    return ZenohFlags(args.zenoh_mode, tuple(listen), tuple(args.zenoh_connect or ()), args.zenoh_config)


def client_flags_from_args(args: argparse.Namespace) -> ZenohFlags:
    """flags_from_args for a program that joins a running system (add_zenoh_args(ap, default_listen=())):
    with no endpoint given it connects to the default one (where sitl listens)."""
    flags = flags_from_args(args)
    if not flags.listen and not flags.connect and not flags.config_file:
        return ZenohFlags(flags.mode, (), (DEFAULT_LISTEN,), flags.config_file, flags.extra)
    return flags


def zenoh_config(flags: ZenohFlags):
    """A zenoh.Config for these flags (imported lazily: pure tools need not load zenoh)."""
    import zenoh

    # What the file says, it says deliberately; what it does not, zenoh would default (listen on every
    # interface, scout by multicast): those are set here, to nothing.
    text = _without_comments(_read(flags.config_file)) if flags.config_file else ""
    cfg = zenoh.Config.from_file(flags.config_file) if flags.config_file else zenoh.Config()
    if flags.mode is not None or "mode" not in text:
        cfg.insert_json5("mode", json.dumps(flags.mode or "peer"))
    if "multicast" not in text:
        cfg.insert_json5("scouting/multicast/enabled", "false")
    if flags.listen or "listen" not in text:
        cfg.insert_json5("listen/endpoints", json.dumps(list(flags.listen)))
    if flags.connect or "connect" not in text:
        cfg.insert_json5("connect/endpoints", json.dumps(list(flags.connect)))
    for key, value in flags.extra.items():
        cfg.insert_json5(key, json.dumps(value))
    _refuse_wildcard_listen(cfg)
    return cfg


def _refuse_wildcard_listen(cfg) -> None:
    """Whatever the file and flags said, never listen on every interface (zenoh's own default does)."""
    listen = json.loads(cfg.get_json("listen/endpoints"))
    if isinstance(listen, dict):   # zenoh's per-mode default, left in place
        listen = listen.get(json.loads(cfg.get_json("mode")), [])
    wild = [e for e in listen if _unspecified_host(e)]
    if wild:
        raise ZenohSetupError(f"refusing to listen on every interface ({', '.join(wild)}): give explicit "
                              "endpoints (--zenoh-listen tcp/ADDRESS:PORT, or in the config file)")


def _unspecified_host(endpoint: str) -> bool:
    """PROTO/HOST:PORT[#...] whose HOST is the any-address (IPv4's or IPv6's): every interface."""
    host = endpoint.split("/", 1)[-1].split("#", 1)[0].rsplit(":", 1)[0].strip("[]")
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return False   # a name, not an address


class ZenohSetupError(ValueError):
    """The session could not be opened as configured (a port in use, a bad endpoint or config file)."""


def open_session(flags: ZenohFlags):
    import zenoh

    where = f"listen {list(flags.listen) or 'none'}, connect {list(flags.connect) or 'none'}"
    try:
        return zenoh.open(zenoh_config(flags))
    except (zenoh.ZError, UnicodeDecodeError) as e:
        hint = f" (config {flags.config_file})" if flags.config_file else ""
        raise ZenohSetupError(f"cannot open the Zenoh session ({where}){hint}: {e}") from None


def declare_ring_subscriber(session, key: str, size: int):
    """A subscriber whose samples wait in a ring of the newest `size` (inside zenoh: no Python per sample),
    taken with try_recv(); a session of our own making (bridge.local_session) brings its own ring."""
    make_ring = getattr(session, "ring_handler", None)
    if make_ring is None:
        import zenoh
        make_ring = zenoh.handlers.RingChannel
    return session.declare_subscriber(key, make_ring(size))


def _read(path: str) -> str:
    with open(path, encoding="utf-8") as f:
        return f.read()


def _without_comments(text: str) -> str:
    """JSON5 text without its comments, so a key named only in a comment does not count as set."""
    return re.sub(r"/\*.*?\*/|//[^\n]*", "", text, flags=re.S)
