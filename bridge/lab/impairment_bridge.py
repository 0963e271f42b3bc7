"""Impair the pose path live, in user space: subscribe, delay / drop / duplicate, republish - and record it.

    python -m bridge.lab.impairment_bridge --impairment poor_wifi --seed 0 \\
        --pose-in qball/qball2_0/mocap/pose --pose-out lab/qball2_0/mocap/pose \\
        --zenoh-connect tcp/127.0.0.1:7447 --record applied.jsonl

This machine's kernel has no netem, so the impairment of a link is applied
by a program in its path. This one takes the pose link's part of an
impairment file (bridge.impairment): each sample gets its draw (added
latency with jitter, loss incl. bursts, duplication, rate cap) from the
link's seeded stream by the pose's sequence number - the frame number, by
which the batch emulation numbers its draws (bridge.impairment.LinkDrawStream),
so frame k gets the same decision in both - and is republished byte for
byte, capture time and sequence number untouched, when its time comes. Its
added latency counts from the pose's publish stamp, when its publisher sent
it, as the batch emulation counts it from the frame's emission: the hop to
this bridge is then inside the latency asked for, not added to it. A stamp
that is missing, in the future or older than MAX_STAMP_AGE_S (a publisher
whose realtime clock is not this host's) falls back to the pose's arrival,
counted as "arrival_timed"; --delay-from arrival does so for every pose.
Every decision and the time it was really carried out go to --record (JSON
lines), so a run reports the impairment it got beside the one it asked for
(bridge.lab.impaired_relay.applied_summary).
The outer loop then subscribes to --pose-out instead of the original key.
"""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time

from bridge import cli, pose_codec
from bridge.lab.impaired_relay import ImpairedRelay
from bridge.impairment import load_impairment
from bridge.realtime import add_network_priority_arg, request_realtime, stop_flag_on_signals
from bridge.zenoh_session import add_zenoh_args, client_flags_from_args, open_session

MAX_STAMP_AGE_S = 0.5   # beyond any hop on a working network; an older stamp is a clock that is not ours


def publish_age_s(publish_time_ns: int, now_realtime_ns: int) -> float | None:
    """How long ago a pose's publisher sent it, from its publish stamp (None: no usable stamp)."""
    age = (now_realtime_ns - publish_time_ns) / 1e9
    return age if publish_time_ns > 0 and 0.0 <= age <= MAX_STAMP_AGE_S else None


def submit_pose(relay: ImpairedRelay, payload: bytes, from_publish: bool = True) -> None:
    """A pose to the relay, numbered by its sequence number, so frame k gets the batch's draw for frame k, its
    latency counted from its publish stamp (from_publish; else, or without a usable stamp, from its arrival).
    A payload that is no pose is passed on as it came, since impairing is not filtering: it takes the number
    after the last, and its record says seq -1."""
    try:
        pose = pose_codec.decode(payload)
    except pose_codec.PoseDecodeError:
        relay.submit(payload, {"seq": -1})
        return
    ago = publish_age_s(pose.publish_time_ns, relay.clock.time_ns()) if from_publish else None
    relay.submit(payload, {"seq": pose.seq}, pose.seq, ago)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--impairment", required=True, help="a name in bridge/impairments or a file")
    ap.add_argument("--seed", type=cli.integer(0, 2**63 - 1), default=0)
    ap.add_argument("--pose-in", required=True, type=cli.key_expr)
    ap.add_argument("--pose-out", required=True, type=cli.key_expr)
    ap.add_argument("--record", type=cli.out_file, help="JSON lines of every decision and when it was carried out")
    ap.add_argument("--duration", type=cli.number(0.0, 1e7, above=True), help="stop after this many seconds")
    ap.add_argument("--delay-from", choices=("publish", "arrival"), default="publish",
                    help="count each pose's added latency from its publish stamp (default: the link from its "
                         "sender) or from its arrival here (a publisher whose clock is not synchronised)")
    add_network_priority_arg(ap)
    add_zenoh_args(ap, default_listen=())
    args = ap.parse_args(argv)
    # before zenoh's and the relay's threads start: they inherit it
    request_realtime(args.rt_priority or None, args.cpu_latency_us)
    imp = cli.start("impairment-bridge", lambda: load_impairment(args.impairment))   # names file and key
    session = cli.start("impairment-bridge", lambda: open_session(client_flags_from_args(args)))
    pub = session.declare_publisher(args.pose_out, express=True)
    out = open(args.record, "w") if args.record else None
    lock = threading.Lock()

    def record(entry):
        with lock:
            out.write(json.dumps(entry) + "\n")

    relay = ImpairedRelay(imp.mocap, args.seed, "mocap", pub.put, record if out else None)

    sub = session.declare_subscriber(args.pose_in,
                                     lambda sample: submit_pose(relay, bytes(sample.payload.to_bytes()),
                                                                args.delay_from == "publish"))
    print(f"impairment-bridge: {args.pose_in} -> {args.pose_out} under {imp.name}", flush=True)
    stop = stop_flag_on_signals()
    stop.wait(args.duration)
    sub.undeclare()
    time.sleep(0.2)
    relay.close()
    if out:
        out.close()
    print(f"impairment-bridge: {relay.counts}", flush=True)
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
