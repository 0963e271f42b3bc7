"""Zenoh sessions from command-line flags, loopback and no multicast unless asked.

Zenoh's own defaults listen on every interface and scout by multicast; on a lab
network that finds (and talks to) whatever else is running. Every program here
builds its config through `zenoh_config`: multicast scouting is off, and the
endpoints are exactly the ones given (default: listen on 127.0.0.1). A config
file (`--zenoh-config`, JSON5) is loaded first; explicit flags then override
it, and multicast stays off unless that file turns it on deliberately.
"""
from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field

from bridge import cli

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class ZenohFlags:
    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    extra: dict = field(default_factory=dict)  # dotted-key -> JSON value, for tests and tools


def add_zenoh_args(ap: argparse.ArgumentParser, default_listen: tuple[str, ...] = (DEFAULT_LISTEN,)) -> None:
    g = ap.add_argument_group("zenoh")
    g.add_argument("--zenoh-mode", choices=("peer", "client", "router"), default="peer")
    g.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT", type=cli.zenoh_endpoint,
                   help=f"endpoint to listen on, repeatable (default {' '.join(default_listen) or 'none'})")
    g.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT", type=cli.zenoh_endpoint,
                   help="endpoint to connect to, repeatable")
    g.add_argument("--zenoh-config", metavar="FILE", type=cli.in_file, help="a zenoh JSON5 config file, applied first")
    ap.set_defaults(_zenoh_default_listen=default_listen)


def flags_from_args(args: argparse.Namespace) -> ZenohFlags:
    listen = args.zenoh_listen if args.zenoh_listen is not None else list(args._zenoh_default_listen)
    return ZenohFlags(args.zenoh_mode, tuple(listen), tuple(args.zenoh_connect or ()), args.zenoh_config)


def client_flags_from_args(args: argparse.Namespace) -> ZenohFlags:
    """flags_from_args for a program that joins a running system (add_zenoh_args(ap, default_listen=())):
    with no endpoint given it connects to the default one (where sitl listens)."""
    flags = flags_from_args(args)
    if not flags.listen and not flags.connect:
        return ZenohFlags(flags.mode, (), (DEFAULT_LISTEN,), flags.config_file, flags.extra)
    return flags


def zenoh_config(flags: ZenohFlags):
    """A zenoh.Config for these flags (imported lazily: pure tools need not load zenoh)."""
    import zenoh

    if flags.config_file:
        cfg = zenoh.Config.from_file(flags.config_file)
        file_sets_multicast = _file_mentions_multicast(flags.config_file)
    else:
        cfg = zenoh.Config()
        file_sets_multicast = False
    cfg.insert_json5("mode", json.dumps(flags.mode))
    if not file_sets_multicast:
        cfg.insert_json5("scouting/multicast/enabled", "false")
    if flags.listen or not flags.config_file:
        cfg.insert_json5("listen/endpoints", json.dumps(list(flags.listen)))
    if flags.connect or not flags.config_file:
        cfg.insert_json5("connect/endpoints", json.dumps(list(flags.connect)))
    for key, value in flags.extra.items():
        cfg.insert_json5(key, json.dumps(value))
    return cfg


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


def _file_mentions_multicast(path: str) -> bool:
    with open(path, encoding="utf-8") as f:
        return "multicast" in f.read()
