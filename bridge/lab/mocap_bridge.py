"""`mocap-bridge`: a real motion-capture stream -> the Zenoh pose key and payload `sitl` publishes.

    mocap-bridge --natnet 192.168.1.10:1510 --local-ip 192.168.1.20 --rigid-body qball2 --axes y-up \\
        --vehicle-id qball2_0 --zenoh-connect tcp/192.168.1.20:7447

OptiTrack Motive (or `sitl --natnet`) is read with the `natnet` client library
in unicast (no multicast anywhere); the rigid body is chosen by name from the
server's model definitions; each frame becomes a pose (bridge.lab.mocap_stream:
axes converted by bridge.frames, capture time and sequence from the stream)
published express at real-time priority, dropped rather than queued, on
`{prefix}/{vehicle}/mocap/pose`. The stream's state goes to
`{prefix}/{vehicle}/mocap/status` (JSON) on every change and once a second:
"waiting" until the first frame, "ok", "stale" after --stale-s without a frame
(publication has stopped by then: there is nothing to publish), "lost" after
--lost-s; the outer loop's own pose failsafes act on the missing poses.
Bad frames (body missing or untracked, non-finite, out of order) are counted
by reason, never published.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import threading
import time
from collections import deque

import zenoh

from bridge import cli, pose_codec
from bridge.keys import DEFAULT_PREFIX, VehicleKeys, default_vehicle_id
from bridge.lab.mocap_stream import OK, BodyFrame, MocapConverter, StreamWatch
from bridge.realtime import percentiles, stop_flag_on_signals
from bridge.zenoh_session import add_zenoh_args, client_flags_from_args, open_session


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mocap-bridge", description=__doc__.splitlines()[0])
    ap.add_argument("--natnet", default="127.0.0.1:1510", metavar="HOST:PORT", type=cli.host_port,
                    help="the NatNet server's command port")
    ap.add_argument("--local-ip", default="127.0.0.1", type=cli.ipv4, help="this host's address on the mocap network")
    ap.add_argument("--rigid-body", required=True, help="the rigid body's name in the mocap system")
    ap.add_argument("--axes", choices=("y-up", "z-up"), default="y-up", help="the stream's up axis (Motive's setting)")
    ap.add_argument("--clock-hz", type=cli.number(1.0, 1e12), help="the server's stamp clock rate (default: measured "
                    "from the stream)")
    ap.add_argument("--vehicle-id", type=cli.key_chunk, default=default_vehicle_id())
    ap.add_argument("--key-prefix", type=cli.key_chunk, default=DEFAULT_PREFIX)
    ap.add_argument("--source-id", type=cli.integer(0, 2**32 - 1), default=0, help="the source id the poses carry")
    ap.add_argument("--stale-s", type=cli.number(0.0, 10.0, above=True), default=0.1,
                    help="no frame for this long: status stale")
    ap.add_argument("--lost-s", type=cli.number(0.0, 60.0, above=True), default=1.0,
                    help="no frame for this long: status lost")
    ap.add_argument("--connect-timeout-s", type=cli.number(0.0, 600.0, above=True), default=10.0)
    ap.add_argument("--duration", type=cli.number(0.0, 1e7, above=True), help="stop after this many seconds")
    ap.add_argument("--report", metavar="FILE", type=cli.out_file, help="write the final status as JSON")
    add_zenoh_args(ap, default_listen=())
    return ap


class MocapBridge:
    def __init__(self, args):
        try:   # the vendor protocol is the library's; imported here so --help needs neither it nor a socket
            import natnet
        except ImportError:
            raise cli.MissingExtra("mocap-bridge needs the natnet package: pip install 'qball-sitl[lab]'") from None

        self.args = args
        host, port = args.natnet
        self.keys = VehicleKeys(args.vehicle_id, args.key_prefix)
        self.converter = MocapConverter(args.axes, args.source_id, args.clock_hz)
        self.watch = StreamWatch(args.stale_s, args.lost_s)
        self.latency_us: deque = deque(maxlen=100_000)   # receive -> published, inside this process
        self.frames = 0
        self.body_id: int | None = None
        self.bodies: dict[str, int] = {}
        self.state = "waiting"
        self.server_name = None
        self._described = threading.Event()
        self.session = open_session(client_flags_from_args(args))
        self.pub_pose = self.session.declare_publisher(
            self.keys.mocap_pose, express=True, priority=zenoh.Priority.REAL_TIME,
            congestion_control=zenoh.CongestionControl.DROP)
        self.pub_status = self.session.declare_publisher(self.keys.mocap_status)
        self.client = natnet.NatNetClient(server_ip_address=host, local_ip_address=args.local_ip,
                                          command_port=int(port), use_multicast=False)
        self.client.on_data_description_received_event.handlers.append(self._on_descriptions)
        self.client.on_data_frame_received_event.handlers.append(self._on_frame)

    # -- the library's threads call these --------------------------------------------------
    def _on_descriptions(self, desc) -> None:
        self.bodies = {rb.name: rb.id_num for rb in desc.rigid_bodies}
        self.body_id = self.bodies.get(self.args.rigid_body)
        self._described.set()

    def _on_frame(self, frame) -> None:
        t_rx_ns = time.time_ns()
        mono_rx = time.monotonic()
        if self.body_id is None:
            return
        self.frames += 1
        rb = next((b for b in frame.rigid_bodies if b.id_num == self.body_id), None)
        s = frame.suffix
        f = None if rb is None else BodyFrame(frame.prefix.frame_number, s.timestamp, s.stamp_camera_mid_exposure,
                                              s.stamp_transmit, rb.id_num, rb.pos, rb.rot, bool(rb.tracking_valid))
        pose = self.converter.pose_of(f, t_rx_ns / 1e9)
        if pose is None:
            return
        try:
            payload = pose_codec.encode(dataclasses.replace(pose, publish_time_ns=time.time_ns()))
        except ValueError:
            self.converter.counts["non_finite"] += 1
            return
        self.pub_pose.put(payload)
        self.watch.frame(mono_rx)
        self.latency_us.append((time.monotonic() - mono_rx) * 1e6)

    # -- the main thread -------------------------------------------------------------------
    def status(self) -> dict:
        return {"state": self.state, "rigid_body": self.args.rigid_body, "body_id": self.body_id,
                "axes": self.args.axes, "frames": self.frames, "counts": dict(self.converter.counts),
                "clock_hz": self.converter.clock_hz or self.converter.measured_hz,
                "clock_measured": self.converter.clock_hz is None,
                "bridge_latency_us": percentiles(list(self.latency_us)),
                "server": self.server_name}

    def _put_status(self) -> None:
        self.pub_status.put(json.dumps(self.status()).encode())

    def run(self) -> int:
        args = self.args
        stop = stop_flag_on_signals()
        try:
            self.client.connect(timeout=args.connect_timeout_s)
        except TimeoutError:
            print(f"mocap-bridge: no NatNet server answered on {args.natnet} within {args.connect_timeout_s:g} s",
                  file=sys.stderr)
            return 3
        self.client.run_async()
        self.client.request_modeldef()
        if not self._described.wait(args.connect_timeout_s):
            print("mocap-bridge: the server sent no model definitions", file=sys.stderr)
            return 3
        if self.body_id is None:
            print(f"mocap-bridge: no rigid body named {args.rigid_body!r}; the server has {sorted(self.bodies)}",
                  file=sys.stderr)
            return 2
        self.server_name = self.client.server_info.application_name
        print(f"mocap-bridge: {self.server_name} (NatNet "
              f"{self.client.server_info.nat_net_protocol_version}) body {args.rigid_body!r} id {self.body_id}, "
              f"{args.axes} -> poses on {self.keys.mocap_pose}", flush=True)
        t_end = None if args.duration is None else time.monotonic() + args.duration
        next_status = 0.0
        try:
            while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
                now = time.monotonic()
                state = self.watch.state(now)
                if state != self.state:
                    age = "" if self.watch.last_s is None else f" (last frame {now - self.watch.last_s:.2f} s ago)"
                    print(f"mocap-bridge: stream {state}{age}", flush=True)
                    self.state = state
                    self._put_status()
                    next_status = now + 1.0
                elif now >= next_status:
                    self._put_status()
                    next_status = now + 1.0
                stop.wait(0.005 if state == OK else 0.02)
        finally:
            # The library joins its socket threads; one stuck on a dead server must not hold the exit.
            closer = threading.Thread(target=self.client.shutdown, daemon=True)
            closer.start()
            closer.join(2.0)
            final = self.status()
            self._put_status()
            self.session.close()
            if args.report:
                with open(args.report, "w", encoding="utf-8") as f:
                    json.dump(final, f, indent=2)
        print(f"mocap-bridge: stopped; {self.frames} frames, {final['counts']}, "
              f"latency {final['bridge_latency_us']}", flush=True)
        return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return cli.start("mocap-bridge", lambda: MocapBridge(args)).run()


if __name__ == "__main__":
    sys.exit(main())
