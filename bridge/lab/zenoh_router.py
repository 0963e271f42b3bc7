"""`zenoh-router --config router.json5`: a Zenoh router from a config file (the lab's, from zenoh-lab-config).

The Python package ships zenoh's library, not its `zenohd` daemon; this is
the router a lab runs where no zenohd is installed: a session in router
mode that routes, authenticates and enforces the file's access control
until SIGINT/SIGTERM. Its endpoints, mode and scouting are the file's
(bridge.zenoh_session fills in only what the file leaves out: no multicast,
no listening on every interface).
"""
from __future__ import annotations

import argparse
import sys

from bridge import cli
from bridge.realtime import stop_flag_on_signals
from bridge.zenoh_session import ZenohFlags, open_session


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="zenoh-router", description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True, type=cli.in_file, help="a zenoh JSON5 config (mode router)")
    ap.add_argument("--duration", type=cli.number(0.0, 1e9, above=True), help="stop after this many seconds")
    args = ap.parse_args(argv)
    session = cli.start("zenoh-router", lambda: open_session(ZenohFlags(config_file=args.config)))
    stop = stop_flag_on_signals()
    print(f"zenoh-router: routing with {args.config} (zid {session.zid()})", flush=True)
    stop.wait(args.duration)
    session.close()
    print("zenoh-router: stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
