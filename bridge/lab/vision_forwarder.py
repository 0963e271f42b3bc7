"""`vision-forwarder`: the mocap pose from Zenoh -> the autopilot's estimator over MAVLink.

    vision-forwarder --mavlink tcp:127.0.0.1:5760 --message vision_position_estimate --rate-hz 30 \\
        --zenoh-connect tcp/127.0.0.1:7447

Subscribes to the pose key (`{prefix}/{vehicle}/mocap/pose`, what `sitl` or
`mocap-bridge` publishes), and at most --rate-hz (at least 4 Hz, as ArduPilot
asks of an external navigation source; 30-50 Hz typical) sends the newest pose
not yet sent as VISION_POSITION_ESTIMATE or ATT_POS_MOCAP (bridge.external_nav:
NED/FRD, the capture time as the timestamp, a reset counter, the covariance
from --position-sigma-m / --attitude-sigma-rad or "unknown"). At start it reads
every parameter of the autopilot's run-book (bridge/lab/ardupilot_runbook.toml;
PX4's, bridge/lab/px4_runbook.toml, when the heartbeat says PX4, its integers
read byte-wise) and warns, by name, about each that disagrees (it never writes
them: that is the operator's call). On ArduPilot it sets the EKF origin
(--origin, the lab's by default; SET_GPS_GLOBAL_ORIGIN until the vehicle echoes
it, warning if the vehicle holds another) unless --no-origin; PX4's vision-only
EKF needs none. It heartbeats as its own system (bridge.identities), never as
outer-loop's, whose heartbeat the ground-station failsafe watches. Only
HEARTBEAT, PARAM_REQUEST_READ, SET_GPS_GLOBAL_ORIGIN, REQUEST_MESSAGE (the
origin) and the pose messages leave it.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time

from bridge import cli, frames, mavlink_signing, pose_codec
from bridge.autopilot_dialect import ARDUPILOT, PX4, UnknownAutopilot, dialect_of
from bridge.lab import runbook
from bridge.external_nav import (MESSAGES, VISION_POSITION_ESTIMATE, OriginSetter, ResetCounter, covariance,
                                 message_fields)
from bridge.identities import companion_system
from bridge.keys import DEFAULT_PREFIX, VehicleKeys, default_vehicle_id
from bridge.mavlink_v2 import mavutil
from bridge.realtime import stop_flag_on_signals
from bridge.zenoh_session import add_zenoh_args, client_flags_from_args, open_session

M = mavutil.mavlink
MIN_RATE_HZ = 4.0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vision-forwarder", description=__doc__.splitlines()[0])
    ap.add_argument("--mavlink", default="tcp:127.0.0.1:5760", type=cli.mavlink_url,
                    help="the autopilot's MAVLink URL (pymavlink form)")
    ap.add_argument("--message", choices=MESSAGES, default=VISION_POSITION_ESTIMATE)
    ap.add_argument("--rate-hz", type=cli.number(MIN_RATE_HZ, 500.0), default=30.0,
                    help=f"an external navigation source needs >= {MIN_RATE_HZ:g} Hz")
    ap.add_argument("--position-sigma-m", type=cli.number(0.0, 100.0, above=True),
                    help="pose covariance (default: unknown)")
    ap.add_argument("--attitude-sigma-rad", type=cli.number(0.0, 10.0, above=True))
    ap.add_argument("--vehicle-id", type=cli.key_chunk, default=default_vehicle_id())
    ap.add_argument("--key-prefix", type=cli.key_chunk, default=DEFAULT_PREFIX)
    ap.add_argument("--pose-key", type=cli.key_expr, help="default {prefix}/{vehicle}/mocap/pose")
    ap.add_argument("--source-system", type=cli.integer(1, 255),
                    help="MAVLink system id (default: the vehicle's own, as a companion computer's component: what "
                         "MAV_OPTIONS bit 0 still hears; never outer-loop's; see bridge.identities)")
    ap.add_argument("--origin", type=cli.geodetic_origin, default=frames.LAB_ORIGIN, metavar="LAT,LON,ALT",
                    help="the EKF origin to set (default: the lab's)")
    ap.add_argument("--no-origin", action="store_true", help="do not set the EKF origin (a GPS sets it)")
    ap.add_argument("--duration", type=cli.number(0.0, 1e7, above=True))
    ap.add_argument("--report", metavar="FILE", type=cli.out_file)
    mavlink_signing.key_file_arg(ap, "vision-forwarder")
    add_zenoh_args(ap, default_listen=())
    return ap


class Forwarder:
    def __init__(self, args):
        self.args = args
        self.key = args.pose_key or VehicleKeys(args.vehicle_id, args.key_prefix).mocap_pose
        self.cov = covariance(args.position_sigma_m, args.attitude_sigma_rad)
        self.resets = ResetCounter()
        self.lock = threading.Lock()
        self.newest = None
        self.counts = {"received": 0, "refused": 0, "sent": 0, "truth_ignored": 0}
        self.origin = None if args.no_origin else OriginSetter(*args.origin)
        self.runbook = runbook.load_runbook()   # ArduPilot's until the heartbeat says otherwise
        self.dialect = ARDUPILOT
        key = mavlink_signing.key_from_args(args)
        self.conn = mavutil.mavlink_connection(args.mavlink, source_system=args.source_system or 1,
                                               source_component=M.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY,
                                               autoreconnect=False)
        if key is not None:
            mavlink_signing.sign_connection(self.conn, key, mavlink_signing.LINK_IDS["vision-forwarder"])
        self.session = open_session(client_flags_from_args(args))
        self.sub = self.session.declare_subscriber(self.key, self._on_pose)

    def _on_pose(self, sample) -> None:
        try:
            pose = pose_codec.decode(bytes(sample.payload.to_bytes()))
        except pose_codec.PoseDecodeError:
            self.counts["refused"] += 1
            return
        if pose.is_truth or pose.frame != pose_codec.FRAME_WORLD_FLU:
            self.counts["truth_ignored"] += 1
            return
        with self.lock:
            self.counts["received"] += 1
            if self.newest is None or pose.seq != self.newest.seq:
                self.newest = pose

    def check_parameters(self, timeout_s: float = 5.0) -> list[str]:
        """Read the run-book's parameters; return the warnings (also printed)."""
        names = {p.name for p in self.runbook}
        read: dict[str, float | None] = {}
        t_end = time.monotonic() + timeout_s
        next_ask = 0.0
        while time.monotonic() < t_end and len(read) < len(names):
            if time.monotonic() >= next_ask:
                for name in sorted(names - set(read)):
                    self.conn.mav.param_request_read_send(self.conn.target_system or 1, 1, name.encode(), -1)
                next_ask = time.monotonic() + 1.0
            msg = self.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if msg is not None and msg.param_id in names:
                read[msg.param_id] = self.dialect.param_value(float(msg.param_value), msg.param_type)
        warnings = runbook.check(read, self.runbook)
        for w in warnings:
            print(f"vision-forwarder: WARNING {w}", file=sys.stderr, flush=True)
        return warnings

    def _origin_step(self, now: float) -> None:
        o = self.origin
        if o is None or o.state != OriginSetter.PENDING:
            return
        if o.due(now):
            target = self.conn.target_system or 1
            self.conn.mav.set_gps_global_origin_send(target, o.lat_e7, o.lon_e7, o.alt_mm, int(time.time() * 1e6))
            self.conn.mav.command_long_send(target, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                            M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0)

    def _on_vehicle_message(self, msg) -> None:
        if msg.get_type() != "GPS_GLOBAL_ORIGIN" or self.origin is None or self.origin.state != OriginSetter.PENDING:
            return
        state = self.origin.on_echo(msg.latitude, msg.longitude, msg.altitude)
        if state == OriginSetter.CONFIRMED:
            print(f"vision-forwarder: EKF origin set to {self.args.origin} (echoed after {self.origin.sent} "
                  "request(s))", flush=True)
        else:
            print(f"vision-forwarder: WARNING the vehicle's EKF origin is {msg.latitude / 1e7:.7f}, "
                  f"{msg.longitude / 1e7:.7f}, {msg.altitude / 1e3:.3f} m, not {self.args.origin}: it keeps the "
                  "first origin it was given (reboot it to change it)", file=sys.stderr, flush=True)

    def run(self) -> int:
        args = self.args
        stop = stop_flag_on_signals()
        hb = self.conn.wait_heartbeat(timeout=10)
        if hb is None:
            print(f"vision-forwarder: no HEARTBEAT on {args.mavlink}", file=sys.stderr)
            return 3
        try:   # speak as a component of the vehicle's own system (bridge.identities)
            self.conn.mav.srcSystem = companion_system(args.source_system, hb.get_srcSystem(), "vision-forwarder")
            self.dialect = dialect_of(hb.autopilot)
        except (ValueError, UnknownAutopilot) as e:
            print(f"vision-forwarder: {e}", file=sys.stderr)
            return 2
        if self.dialect is PX4:
            self.runbook = runbook.load_runbook(runbook.PX4_RUNBOOK)
            if self.origin is not None:
                # PX4 flies a vision-only EKF in its local frame and needs no origin; it resets its NED origin on
                # every SET_GPS_GLOBAL_ORIGIN, and the echo the setter waits for did not come on a busy link (PX4
                # SIH: 67 resets in a flight, its height estimate 0.8 m RMS off)
                self.origin = None
                print("vision-forwarder: PX4: no EKF origin set (its vision-only EKF flies in its local frame)",
                      flush=True)
        warnings = self.check_parameters()
        print(f"vision-forwarder: {self.key} -> {args.message.upper()} at {args.rate_hz:g} Hz to system "
              f"{self.conn.target_system}; {len(warnings)} parameter warning(s)", flush=True)
        send = getattr(self.conn.mav, f"{args.message}_send")
        period = 1.0 / args.rate_hz
        next_tick = time.monotonic()
        next_hb = 0.0
        last_seq = None
        t_end = None if args.duration is None else time.monotonic() + args.duration
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            now = time.monotonic()
            if now >= next_hb:
                self.conn.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                             M.MAV_STATE_ACTIVE)
                next_hb = now + 1.0
            with self.lock:
                pose = self.newest
            if pose is not None and pose.seq != last_seq and all(map(math.isfinite, pose.position)):
                send(**message_fields(pose, args.message, self.cov, self.resets.update(pose)))
                self.counts["sent"] += 1
                last_seq = pose.seq
            self._origin_step(now)
            while (msg := self.conn.recv_msg()) is not None:   # keep the link drained; only the origin is read
                self._on_vehicle_message(msg)
            next_tick += period
            stop.wait(max(0.0, next_tick - time.monotonic()))
        self.sub.undeclare()
        self.session.close()
        origin = None if self.origin is None else {"state": self.origin.state, "requests": self.origin.sent,
                                                   "echo": self.origin.echo}
        report = {"counts": self.counts, "resets": self.resets.count, "parameter_warnings": warnings, "origin": origin,
                  "message": args.message, "rate_hz": args.rate_hz}
        if args.report:
            with open(args.report, "w", encoding="utf-8") as f:
                json.dump(report, f, indent=2)
        print(f"vision-forwarder: stopped; {self.counts}", flush=True)
        return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return cli.start("vision-forwarder", lambda: Forwarder(args)).run()


if __name__ == "__main__":
    sys.exit(main())
