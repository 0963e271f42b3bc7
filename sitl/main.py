"""`sitl --vehicle qball2`: the simulated QBall 2 on MAVLink (an ArduCopter to its clients) and mocap on Zenoh.

The process is wiring: a fixed-rate loop (bridge.realtime) steps the
simulation (sitl.simulation), serves MAVLink (bridge.mavlink_endpoint +
sitl.mavlink_server) and publishes poses and status on Zenoh. Each step:
read what arrived (within a time budget), step the vehicle, publish the
mocap frames that are due, send telemetry, flush. SIGINT/SIGTERM end the run
with a timing report (STATUSTEXT, the status key, and stdout).

Several vehicles at once: --instance N moves the default MAVLink port to
5760 + 10 N, the system id to N + 1 and the vehicle id to qball2_N, as
ArduPilot's SITL -I does; --key-prefix separates runs sharing a router.
"""
from __future__ import annotations

import argparse
from collections import deque
import dataclasses
import gc
import json
import math
import sys

import numpy as np
import zenoh

from bridge import cli, frames, mavlink_signing, plan_epoch, pose_codec
from bridge.keys import VehicleKeys, default_vehicle_id
from bridge.mavlink_endpoint import Endpoint
from bridge.natnet_server import BodySample, NatNetServer, frame_of_data
from bridge.clock import SYSTEM
from bridge.realtime import (LOOP_JITTER_STREAM, DeadlineClock, add_cpu_latency_arg, on_stop_signals,
                             request_realtime)
from bridge.zenoh_session import add_zenoh_args, flags_from_args, open_session
from bridge.kernel_watch import KernelWatch, OverrunWarning
from bridge.live_view import LiveFeed, add_foxglove_args
from sitl.autopilot import CRITICAL, INFO
from sitl.simulation import Simulation, param_table
from sitl.mavlink_server import MavlinkServer
from sitl.params import SetRefused, load_param_files, parse_assignment
from sitl.mocap_emulator import truth_pose
from sitl.rehearsal import rehearse
from sitl.scenario import load_scenario
from sitl.telemetry import Origin, Telemetry
from sitl.vehicle_profile import load_profile
from sitl import truth_view

VIEW_RATE_HZ = 50.0   # sitl --foxglove's records a second: a viewer's frame rate, not the loop's

# ArduPilot SITL's default home (CMAC, Canberra); any lab can set its own.
NATNET_BODY_ID = 1
READ_BUDGET_FRACTION = 0.3    # of a period, for reading and handling input: a flood cannot take the loop


def _assignment(text: str) -> tuple[str, float]:
    try:
        return parse_assignment(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="sitl", description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default="qball2", help="vehicle profile: a name in bridge/vehicles or a file")
    ap.add_argument("--scenario", default="lab", help="a name in sitl/scenarios or a file (default lab)")
    ap.add_argument("--mavlink", action="append", metavar="URL", type=cli.mavlink_url,
                    help="tcpin:/tcp:/udpin:/udpout:HOST:PORT, repeatable (default tcpin:127.0.0.1:5760+10*instance)")
    ap.add_argument("--instance", type=cli.integer(0, 253), default=0,
                    help="vehicle instance: ports, system id, vehicle id")
    ap.add_argument("--sysid", type=cli.integer(1, 254), help="MAVLink system id (default instance + 1)")
    ap.add_argument("--vehicle-id", type=cli.key_chunk, help="Zenoh vehicle id (default qball2_<instance>, whatever the profile: every "
                         "program's default, bridge.keys.default_vehicle_id)")
    ap.add_argument("--key-prefix", type=cli.key_chunk, default="qball", help="Zenoh key prefix")
    # Above ~50 the 500 Hz step no longer fits its period on any machine; below 0.01 a run never ends.
    ap.add_argument("--speed", type=cli.number(0.01, 50.0), default=1.0, help="simulated seconds per wall second")
    ap.add_argument("--tlog", metavar="FILE", type=cli.out_file, help="record all MAVLink traffic (standard .tlog)")
    ap.add_argument("--seed", type=cli.integer(0, 2**63 - 1), default=0)
    ap.add_argument("--direct", action="store_true",
                    help="accept SET_ACTUATOR_CONTROL_TARGET (sets QB_DIRECT_ENABLE=1) for AMRC/ANNC")
    ap.add_argument("--defaults", metavar="FILE[,FILE...]", type=lambda text: [p for p in text.split(",") if p],
                    default=[], help="ArduPilot-format parameter files (.parm: NAME VALUE or NAME,VALUE a line, '#' "
                                     "comments), loaded at boot in order as ArduPilot SITL's --defaults; an unknown "
                                     "name, a read-only one, a bad value or a garbled line refuses the start, each "
                                     "named with its file and line")
    ap.add_argument("--param-metadata", metavar="FILE", type=cli.out_file,
                    help="write the parameters' documentation (units, ranges, descriptions) as ArduPilot's "
                         "apm.pdef.xml for ground stations (MAVProxy: param set_xml_filepath FILE) and exit")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", type=_assignment,
                    help="set a parameter at boot, after --defaults (repeatable; checked "
                         "against the parameter's range; e.g. MAV_GCS_SYSID=245 MAV_OPTIONS=1 refuses everyone else)")
    ap.add_argument("--warmup", type=cli.number(0.0, 600.0), default=1.0,
                    help="seconds after boot before arming is allowed")
    ap.add_argument("--origin", type=cli.geodetic_origin, default=frames.LAB_ORIGIN,
                    metavar="LAT,LON,ALT", help="geodetic position of the lab origin (home)")
    ap.add_argument("--start", type=cli.numbers(4, "--start", -1e4, 1e4), default=(0.0, 0.0, 0.0, 0.0),
                    metavar="X,Y,Z,YAW", help="where the vehicle sits at boot, W frame [m, rad]")
    ap.add_argument("--truth-rate", type=cli.number(0.0, 500.0), default=100.0,
                    help="ground-truth pose rate [Hz], 0 = off")
    ap.add_argument("--natnet", metavar="HOST:PORT", type=cli.host_port,
                    help="also serve the emulated mocap as an OptiTrack NatNet server (unicast) on this command port")
    ap.add_argument("--natnet-body", default="qball2", help="the rigid body's name in the NatNet stream")
    ap.add_argument("--natnet-axes", choices=frames.MOCAP_AXES, default="y-up",
                    help="the NatNet stream's axes (Motive streams y-up by default)")
    ap.add_argument("--natnet-stop-s", type=cli.number(0.0),
                    help="stop streaming NatNet frames after this many simulated seconds (a mocap outage)")
    ap.add_argument("--no-zenoh-poses", action="store_true",
                    help="do not publish mocap poses on Zenoh (the hardware layout: a mocap bridge does)")
    add_foxglove_args(ap, "the simulated vehicle's true state (sitl.truth_view's channels, at 50 Hz)")
    ap.add_argument("--loop-jitter-s", type=cli.number(0.0, 0.1), default=0.0,
                    help="put each loop wake off by |N(0, this)| (an impairment file's process.loop_jitter_s)")
    ap.add_argument("--rt-priority", type=cli.integer(0, 99), default=50,
                    help="SCHED_FIFO priority to ask for (0 = do not ask)")
    add_cpu_latency_arg(ap)
    ap.add_argument("--duration", type=cli.number(0.0, 1e7, above=True), help="stop after this many simulated seconds")
    ap.add_argument("--report", metavar="FILE", type=cli.out_file,
                    help="write the final status (timing, counters) as JSON")
    mavlink_signing.key_file_arg(ap, "sitl")
    ap.add_argument("--signing-state", metavar="FILE", type=cli.out_file,
                    help="with --signing-key: where the newest timestamp of every signed stream is kept across "
                         "restarts, as ArduPilot stores it (default: beside the key, KEY.streams.json)")
    add_zenoh_args(ap)
    return ap


class SitlProcess:
    """The process's parts, built from its flags. `clock`, `session` and `mavlink_sockets` are where the
    lockstep pipeline (tools.flights.lockstep) joins it: a simulated clock, an in-process session, socketpair ends
    as MAVLink links (each `(name, socket)`); by default the host's clock, a Zenoh session from the flags
    and the --mavlink links."""

    def __init__(self, args, clock=SYSTEM, session=None, mavlink_sockets=None):
        self.args = args
        self.clock = clock
        profile = load_profile(args.vehicle)
        scenario = load_scenario(args.scenario)
        self.sysid = args.sysid if args.sysid is not None else args.instance + 1
        self.keys = VehicleKeys(args.vehicle_id or default_vehicle_id(args.instance), args.key_prefix)
        x0, y0, z0, yaw0 = args.start
        # Compile (or load from numba's cache) every kernel the loop can call before its clock starts.
        rehearse(profile, scenario, args.seed)
        self.sim = Simulation(profile, scenario, args.seed, self.sysid, args.direct, args.warmup,
                           (x0, y0, z0), yaw0, source_id=args.instance)
        if self.sim.autopilot.lift_problem is not None:
            print(f"sitl: arming will be refused: {self.sim.autopilot.lift_problem.long()}", file=sys.stderr, flush=True)
        for line in load_param_files(self.sim.params, args.defaults):
            print(f"sitl: defaults {line}", file=sys.stderr, flush=True)
        for name, value in args.param:
            try:
                self.sim.params.set(name, value)
            except SetRefused as e:
                raise ValueError(f"--param: {e}") from None
        urls = args.mavlink or ([] if mavlink_sockets is not None else [f"tcpin:127.0.0.1:{5760 + 10 * args.instance}"])
        key = mavlink_signing.key_from_args(args)
        streams = None
        if key is not None:   # the replay table, across connections and restarts (bridge.mavlink_signing)
            streams = mavlink_signing.SigningStreams(args.signing_state or
                                                     mavlink_signing.state_path_for(args.signing_key))
        self.write_failures: dict[str, str] = {}
        self.endpoint = Endpoint(urls, self.sysid, 1, args.tlog, signing_key=key, clock=clock,
                                 signing_streams=streams)
        for name, sock in mavlink_sockets or ():
            self.endpoint.attach(sock, name)
        self.telemetry = Telemetry(self.sim, Origin(*args.origin), uid=0x51B0_0000 + self.sysid, clock=clock)
        self.server = MavlinkServer(self.sim, self.endpoint, self.telemetry, self.sysid)
        self.server.sim_time_of_realtime = self.sim_time_of_realtime
        self.session = session if session is not None else open_session(flags_from_args(args))
        # Poses are control data: sent at once (express: no batching with other traffic), at real-time
        # priority, and dropped rather than queued when the network backs up (a late pose is a stale pose).
        pose_qos = dict(express=True, priority=zenoh.Priority.REAL_TIME, congestion_control=zenoh.CongestionControl.DROP)
        self.pub_pose = self.session.declare_publisher(self.keys.mocap_pose, **pose_qos)
        self.pub_truth = self.session.declare_publisher(self.keys.truth_pose, **pose_qos)
        self.pub_status = self.session.declare_publisher(self.keys.sitl_status)
        # The outer loop's trajectory zero (bridge.plan_epoch): scenario events on the trajectory clock wait
        # for it. The callback only hands the message over; the loop decodes, checks and counts it.
        self.events = {"clock": scenario.event_clock, "plan_id": None, "zero_realtime_s": None,
                       "zero_sim_s": None, "plans_ignored": 0, "rejected": {}}
        self._plan_inbox: deque[bytes] = deque(maxlen=16)   # a flood keeps the newest few
        self.sub_plan = self.session.declare_subscriber(
            self.keys.outer_loop_plan, lambda sample: self._plan_inbox.append(sample.payload.to_bytes()))
        self.published = {"mocap": 0, "truth": 0, "encode_errors": 0, "natnet": 0}
        self.view = None
        if args.foxglove is not None:   # before the loop: a view that cannot start stops sitl here (LiveViewError)
            self.view = LiveFeed("sitl.truth_view", {"columns": truth_view.COLUMNS, "name": "sitl"},
                                 args.foxglove_host, args.foxglove,
                                 on_failure=lambda text: print(f"sitl: {text}", file=sys.stderr, flush=True))
            self.view_every = max(1, round(1.0 / (VIEW_RATE_HZ * self.sim.dt)))
            self.view_row = np.zeros(len(truth_view.COLUMNS))
            print(f"sitl: live view for Foxglove on {self.view.url}", file=sys.stderr, flush=True)
        self.natnet = None
        self._natnet_zero_ns: int | None = None   # the NatNet frames' timestamp zero (the first frame's stamp)
        if args.natnet:
            host, port = args.natnet
            self.natnet = NatNetServer(host, port, [(args.natnet_body, NATNET_BODY_ID)], clock.monotonic)
        self.scheduling = None
        self.loop = None
        self.overruns: OverrunWarning | None = None
        self.busy_ns = 0
        self.setpoints_per_tick = [0, 0, 0]   # ticks that read 0, 1, 2+ setpoints while a client streams
        self.stop_reason: str | None = None
        self._next_status_t = 0.0
        self._end_tick = None

    # -- status ------------------------------------------------------------------------
    def bad_inputs(self) -> int:
        c = self.endpoint.counters()
        return (c["bad_prefix_bytes"] + c["bad_crc"] + c["bad_frame"] + c["unknown_msg"]
                + sum(v for k, v in self.server.rejected.items() if k != "not_for_us"))

    def status(self) -> dict:
        sim, ap = self.sim, self.sim.autopilot
        return {
            "t_sim_s": sim.t,
            "mode": ap.mode_name, "armed": ap.armed, "landed": sim.vehicle.landed,
            "system_status": ap.system_status, "guided_timeout": ap.timed_out,
            "position_w": [float(v) for v in sim.vehicle.x[0:3]],
            "scheduling": self.scheduling.describe(),
            "timing": self.loop.stats.summary() | {"slips": self.loop.slips} | self.overruns.summary(),
            # Poses carry sim time; this maps it to this host's clocks:
            # wall = zero + t_sim / speed (a slip moves the zero).
            "clock": {"speed": self.args.speed, "dt_s": sim.dt,
                      "sim_zero_monotonic_ns": self.loop.start_ns,
                      "sim_zero_realtime_ns": self.loop.start_ns + self._realtime_offset_ns()},
            "links": self.endpoint.counters(),
            "signing": self.args.signing_key is not None,
            "signing_refused": {} if self.endpoint.signing_streams is None else self.endpoint.signing_streams.refused,
            "write_failures": self.write_failures,
            "mavlink": self.server.counters(),
            "autopilot": dict(ap.counters),
            # While a client streams setpoints: ticks that read none, one, or more (a 500 Hz client in step
            # with the ticks delivers one to each; none then two is a command that missed its tick).
            "setpoints_per_tick": dict(zip(("0", "1", "2+"), self.setpoints_per_tick, strict=True)),
            "mocap": self.published | {"dropped": sim.mocap.dropped},
            "external_nav": sim.external_nav.summary(),
            "natnet": None if self.natnet is None else self.natnet.counts | {"clients": len(self.natnet.clients)},
            "live_view": None if self.view is None else dict(self.view.counts),
            "bad_inputs": self.bad_inputs(),
            "events": self.events,
        }

    def _take_plans(self) -> None:
        """Plan messages since the last step: the first valid one of the plan the commander bound over MAVLink
        (bridge.plan_epoch) schedules the scenario's events; any other is refused and counted."""
        while self._plan_inbox:
            data = self._plan_inbox.popleft()
            try:
                epoch = plan_epoch.decode(data, self.clock.time())
            except plan_epoch.PlanEpochError as e:
                self._plan_refused(e.reason)
                continue
            if epoch.plan_id != self.server.bound_plan_id and self.events["plan_id"] is None:
                self._plan_refused("not_the_commanders")   # a stranger's, or the commander's not bound yet
                continue
            if self.events["plan_id"] is None:
                zero_sim = self.sim_time_of_realtime(epoch.trajectory_zero_realtime_s)
                self.events.update(plan_id=epoch.plan_id, zero_realtime_s=epoch.trajectory_zero_realtime_s,
                                   zero_sim_s=zero_sim)
                if self.sim.schedule_events(zero_sim):
                    print(f"sitl: scenario events timed from the trajectory's zero, t_sim {zero_sim:.3f} s "
                          f"(plan {epoch.plan_id:08x})", flush=True)
            elif epoch.plan_id != self.events["plan_id"]:
                self.events["plans_ignored"] += 1   # a second flight's plan: the first one's events stand

    def _plan_refused(self, reason: str) -> None:
        self.events["rejected"][reason] = self.events["rejected"].get(reason, 0) + 1

    def _put_status(self) -> None:
        self.pub_status.put(json.dumps(self.status()).encode())

    # -- the loop ----------------------------------------------------------------------
    def _publish_poses(self) -> None:
        sim = self.sim
        if self.natnet is not None:
            self.natnet.poll()
        for pose in sim.mocap.due(sim.t):
            if not self.args.no_zenoh_poses:
                self._put(self.pub_pose, pose, "mocap")
            if self.natnet is not None and (self.args.natnet_stop_s is None or sim.t < self.args.natnet_stop_s):
                self._serve_natnet(pose)
        rate = self.args.truth_rate
        if rate > 0:
            every = max(1, round(1.0 / (rate * sim.dt)))
            if sim.tick % every == 0:
                self._put(self.pub_truth, truth_pose(sim.tick // every, sim.t, sim.vehicle.x, self.args.instance),
                          "truth")
        if self.view is not None and sim.tick % self.view_every == 0:
            truth_view.fill(self.view_row, sim.t, sim.vehicle.x, sim.autopilot.armed, sim.autopilot.mode)
            self.view.offer(self.view_row)

    def realtime_of(self, t_sim: float) -> float:
        """The CLOCK_REALTIME instant [s] at which the simulation reaches t_sim (poses are stamped with it,
        as a real mocap system stamps its frames, so a client compares them with its own clock)."""
        return (self.loop.start_ns + self._realtime_offset_ns()) / 1e9 + t_sim / self.args.speed

    def _serve_natnet(self, pose) -> None:
        """One frame to the NatNet clients: mocap axes, stamped as Motive stamps (mid-exposure = capture,
        transmit = now, on this host's monotonic clock in ns), frame number = the pose's sequence.

        The frame's timestamp [s] counts on the stamps' own clock from the first frame, as Motive's does: a
        client reading the stamp clock's rate off the stream (bridge.lab.mocap_stream) then measures exactly
        1e9 ticks/s even when the simulation has slipped (a stall re-anchors sim time on the wall clock; the
        frame's sim time alone would then drift from its stamps)."""
        if not (np.all(np.isfinite(pose.position)) and np.all(np.isfinite(pose.quaternion))):
            self.published["encode_errors"] += 1
            return
        p_m, q_m = frames.world_to_mocap(self.args.natnet_axes, pose.position, pose.quaternion)
        now = self.clock.monotonic_ns()
        captured = self.loop.start_ns + int(round(pose.capture_time_s / self.args.speed * 1e9))
        if self._natnet_zero_ns is None:
            self._natnet_zero_ns = captured
        body = BodySample(NATNET_BODY_ID, tuple(float(v) for v in p_m), q_m)
        self.natnet.send_frame(frame_of_data(pose.seq, [body], (captured - self._natnet_zero_ns) / 1e9, captured,
                                             now, now))
        self.published["natnet"] += 1

    def sim_time_of_realtime(self, t_rt: float) -> float:
        """Inverse of realtime_of (an external pose's capture time -> simulation time)."""
        if self.loop is None:
            return float("nan")
        return (t_rt - (self.loop.start_ns + self._realtime_offset_ns()) / 1e9) * self.args.speed

    def _realtime_offset_ns(self) -> int:
        """CLOCK_REALTIME - CLOCK_MONOTONIC now. Read at every use, never once at boot: the loop runs on the
        monotonic clock, the clients judge a pose's age on their realtime clock, and a slewed or stepped
        realtime clock (NTP; seen here on a fresh VM: realtime ran 0.5 % fast for minutes) would otherwise
        age every pose by the drift so far - 5 ms/s took a live flight into the stale-pose failsafe."""
        return self.clock.time_ns() - self.clock.monotonic_ns()

    def _put(self, pub, pose, what: str) -> None:
        try:
            payload = pose_codec.encode(dataclasses.replace(
                pose, capture_time_s=self.realtime_of(pose.capture_time_s), publish_time_ns=self.clock.time_ns()))
        except ValueError:
            self.published["encode_errors"] += 1   # a non-finite state is never put on the wire
            return
        pub.put(payload)
        self.published[what] += 1

    def start(self) -> None:
        """The loop's clock starts here: simulation time 0 is now."""
        args, sim = self.args, self.sim
        self.scheduling = request_realtime(args.rt_priority or None, args.cpu_latency_us)
        period_ns = int(round(sim.dt_ns / args.speed))
        print(f"sitl: {sim.profile.name} sysid {self.sysid} on {', '.join(l.url for l in self.endpoint.links)}; "
              f"poses on {self.keys.mocap_pose}; scenario {sim.scenario.name}; {self.scheduling.describe()}",
              flush=True)
        self.server.statustext(INFO, f"QBall2 SITL {self.scheduling.describe()}")
        self.loop = DeadlineClock(period_ns, jitter_s=args.loop_jitter_s,
                                  rng=np.random.default_rng([args.seed, LOOP_JITTER_STREAM]), clock=self.clock)
        self._end_tick = None if args.duration is None else int(round(args.duration / sim.dt))
        self.overruns = OverrunWarning("sitl", KernelWatch())

    def step(self) -> bool:
        """One tick of the loop (its deadline just reached); False once the run should end."""
        sim = self.sim
        t0 = self.clock.monotonic_ns()
        ap = sim.autopilot
        before = ap.counters["setpoints"] + ap.counters["direct_setpoints"]
        self.endpoint.poll(int(self.loop.period_ns * READ_BUDGET_FRACTION), self.server.handle)
        if ap.armed and ap.last_setpoint_t is not None:   # a client is streaming: how many reached this tick
            got = ap.counters["setpoints"] + ap.counters["direct_setpoints"] - before
            self.setpoints_per_tick[min(got, 2)] += 1
        if self._plan_inbox:
            self._take_plans()
        sim.step()
        self._publish_poses()
        for ev in sim.autopilot.events:
            self.server.statustext(ev.severity, ev.text)
        sim.autopilot.events.clear()
        self.server.send_heartbeat_if_due()
        self.server.send_streams()
        self.endpoint.flush()
        self._check_writes()
        if sim.t >= self._next_status_t:
            self._next_status_t += 1.0
            sim.bad_inputs = self.bad_inputs()
            self._put_status()
        t1 = self.clock.monotonic_ns()
        busy = t1 - t0
        self.overruns.check(busy, t1, self._doing)
        self.busy_ns += busy
        sim.load_permille = 0.99 * sim.load_permille + 0.01 * (1000.0 * busy / self.loop.period_ns)
        if self._end_tick is not None and sim.tick >= self._end_tick:
            self.stop_reason = "duration reached"
        return self.stop_reason is None

    def _doing(self) -> str:
        ap = self.sim.autopilot
        return (f"stepping t_sim {self.sim.t:.3f} s in {ap.mode_name}, {'armed' if ap.armed else 'disarmed'}, "
                f"{'landed' if self.sim.vehicle.landed else 'flying'}")

    def run(self) -> int:
        # Everything built so far lives for the whole run: keep it out of the
        # collector's generations, so a collection costs less inside the loop.
        # Before the loop's clock starts: the collection itself takes tens of
        # milliseconds, which after start() made the first ticks late.
        gc.collect()
        gc.freeze()
        self.start()
        try:
            while self.stop_reason is None:
                self.loop.wait()
                self.step()
        except BaseException as e:
            # Whatever stopped the loop, the process ends: its links and its Zenoh session closed (their
            # threads would otherwise keep a dead vehicle's port open, deaf to SIGTERM), then the error.
            self.stop_reason = f"error: {type(e).__name__}: {e}"
            try:
                self.shutdown()
            except Exception:  # noqa: BLE001 - the first error is the one to report
                pass
            raise
        return self.shutdown()

    def _check_writes(self, now_s: float | None = None) -> None:
        """What sitl writes as it flies (the tlog, the signing state) never stops it: a failure is said once
        (STATUSTEXT and stderr) and counted in the status; the vehicle flies on without it. now_s: the
        monotonic time the signing state's saving is judged at (inf: save whatever changed)."""
        tlog = self.endpoint.tlog
        if tlog is not None and tlog.failed is not None and "tlog" not in self.write_failures:
            self._write_failed("tlog", f"tlog dropped: {tlog.failed}")
        streams = self.endpoint.signing_streams
        if streams is not None:
            try:
                streams.save_if_due(self.clock.monotonic() if now_s is None else now_s)
            except OSError as e:
                if "signing_state" not in self.write_failures:
                    self._write_failed("signing_state", f"signing state not saved: {e.strerror or e}")

    def _write_failed(self, what: str, text: str) -> None:
        self.write_failures[what] = text
        self.server.statustext(CRITICAL, text)
        print(f"sitl: {text}; flying on", file=sys.stderr, flush=True)

    def shutdown(self) -> int:
        summary = self.loop.stats.one_line()
        self.server.statustext(CRITICAL if self.loop.stats.misses else INFO, f"SITL stop: {summary}"[:50])
        self.endpoint.flush()
        status = self.status() | {"stop_reason": self.stop_reason}
        self.pub_status.put(json.dumps(status).encode())
        if self.args.report:
            try:
                with open(self.args.report, "w", encoding="utf-8") as f:
                    json.dump(status, f, indent=2)
            except OSError as e:
                print(f"sitl: the report {self.args.report} could not be written: {e.strerror or e}", file=sys.stderr)
        print(f"sitl: stopped ({self.stop_reason}) after {self.sim.t:.1f} s; {self.scheduling.describe()}; "
              f"{summary}; slips {self.loop.slips}; bad inputs {status['bad_inputs']}", flush=True)
        self._check_writes(math.inf)   # the signing state: whatever changed since its last save
        self.endpoint.close()
        if self.natnet is not None:
            self.natnet.close()
        if self.view is not None:
            self.view.close()
        self.session.close()
        return 0


def write_param_metadata(args) -> None:
    """The parameter table this sitl would serve (the same flags), as apm.pdef.xml."""
    from pathlib import Path

    from sitl.param_metadata import pdef_xml

    sysid = args.sysid if args.sysid is not None else args.instance + 1
    specs = param_table(load_profile(args.vehicle), sysid, args.direct)
    Path(args.param_metadata).write_bytes(pdef_xml(specs))
    print(f"sitl: {len(specs)} parameters documented in {args.param_metadata}")


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.param_metadata is not None:
            write_param_metadata(args)
            return 0
        proc = SitlProcess(args)
    except cli.SETUP_ERRORS as e:
        print(f"sitl: {e}", file=sys.stderr)
        return 2

    on_stop_signals(lambda name: setattr(proc, "stop_reason", name))
    return proc.run()


if __name__ == "__main__":
    sys.exit(main())
