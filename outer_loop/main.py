"""`outer-loop --scheme grnn`: fly a vehicle from Zenoh mocap poses over MAVLink, against sitl or a real ArduCopter.

Wiring around tested parts: poses (outer_loop.pose_input) -> estimator ->
flight plan (take-off, settle, trajectory, hold, land) -> law -> command
encoding (bridge.command_encoding) -> MAVLink (outer_loop.commander), on a
fixed-rate loop with absolute deadlines (bridge.realtime). Failsafes belong
to this process, not to the law:
- newest pose older than --stale-pose-s: level, zero climb, yaw held (alarm);
- older than --lost-pose-s: LAND;
- vehicle silent for --link-timeout-s (a telemetry gap): the normalized laws
  fly on (they need only the poses; setpoints may still get through), the
  direct laws, which close their attitude loop on the vehicle's ATTITUDE,
  get the level setpoint until telemetry returns;
- the vehicle's heartbeat gone for 3 s or its TCP link closed: stop
  commanding (the vehicle's GUID_TIMEOUT levels it), exit 3 with the reason;
- SIGINT/SIGTERM: LAND, wait for the disarm, exit 0;
- a law output that is not finite is never sent: the level setpoint is.
Each cycle goes to the log (outer_loop.flight_log; a SIGKILL loses at most
that cycle); a status JSON goes to Zenoh at 5 Hz. If the vehicle leaves
GUIDED_NOGPS for anything but LAND (the safety pilot's switch), the process
stops commanding and exits 5. Exit codes: 0 flown,
2 refused to fly (parameters, arming), 3 vehicle lost, 4 no poses, 5 mode taken over.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import deque
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from bridge.actuator_target import DirectScale
from bridge.attitude_target import ClimbScale
from bridge.command_encoding import CommandScale, NonFiniteCommand, NormalizedEncoder, encode_direct
from bridge.config import Num, check, load_toml
from bridge.keys import VehicleKeys
from bridge.realtime import (LOOP_JITTER_STREAM, DeadlineClock, monotonic_ns, on_stop_signals, percentiles,
                             request_realtime)
from bridge.zenoh_session import add_zenoh_args, client_flags_from_args, open_session
from outer_loop.commander import GUIDED_NOGPS, LAND as LAND_MODE, Commander, Refused, VehicleLost
from outer_loop.estimator import PoseEstimator, load_estimator
from outer_loop.failsafes import LOST_POSE_S, STALE_POSE_S
from outer_loop.flight_log import FAILSAFES, PHASES, FlightLogWriter
from outer_loop.flight_plan import LAND, WAIT, FlightPlan
from outer_loop.laws import NORMALIZED, Law
from outer_loop.laws.common import STATE_SIZE
from outer_loop.pose_input import PoseInput
from outer_loop.references import by_name

DEFAULT_GAINS = {"grnn": "grnn_stable", "ecpd": "ecpd_paper", "amrc": "amrc_paper", "annc": "annc_paper"}
SCALE_PARAMS = ("QB_PITCH_MAX", "QB_ROLL_MAX", "QB_CLIMB_MAX", "QB_YAWRATE_MAX")
DIRECT_PARAMS = ("QB_DIRECT_ENABLE", "QB_DIR_F_MAX", "QB_DIR_TRP_MAX", "QB_DIR_TY_MAX")
LAND_WAIT_S = 30.0
_NO_REFERENCE = np.zeros(12)


class FlightRefused(RuntimeError):
    pass


_PROFILE_PART = {"command_scale": {k: Num(0.0, 100.0) for k in
                                   ("pitch_max_rad", "roll_max_rad", "climb_max_m_s", "yaw_rate_max_rad_s")},
                 "limits": {"tilt_max_rad": Num(0.01, 1.5)}}


@dataclass(frozen=True)
class VehicleScale:
    path: str
    values: dict


def load_vehicle_scale(name_or_path: str) -> VehicleScale:
    """The command scale and tilt limit of a vehicle profile (the file sitl flies), checked, nothing else read.

    A bare name is a profile shipped with the sitl package (read as data: the outer
    loop imports no simulator code)."""
    path = Path(name_or_path)
    if "/" not in name_or_path and not name_or_path.endswith(".toml"):
        path = Path(str(resources.files("sitl") / "vehicles" / f"{name_or_path}.toml"))
    raw = load_toml(path)
    part = {k: {kk: raw.get(k, {}).get(kk) for kk in v} for k, v in _PROFILE_PART.items()}
    return VehicleScale(str(path), check(part, _PROFILE_PART, str(path)))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="outer-loop", description=__doc__.splitlines()[0])
    ap.add_argument("--scheme", choices=sorted(DEFAULT_GAINS), default="grnn")
    ap.add_argument("--gains", help="gain file or name (default per scheme: " +
                    ", ".join(f"{k} {v}" for k, v in DEFAULT_GAINS.items()) + ")")
    ap.add_argument("--trajectory", default="lemniscate", help="lemniscate, circle, hover, slow_circle")
    ap.add_argument("--vehicle", default="tcp:127.0.0.1:5760", help="pymavlink URL of the vehicle")
    ap.add_argument("--profile", default="qball2", help="vehicle profile the command scale comes from")
    ap.add_argument("--pose-key", help="Zenoh key of the poses (default: the vehicle id's mocap key)")
    ap.add_argument("--vehicle-id", default="qball2_0")
    ap.add_argument("--key-prefix", default="qball")
    ap.add_argument("--rate", type=float, default=500.0, help="controller rate [Hz]")
    ap.add_argument("--duration", type=float, default=35.0, help="trajectory length [s]")
    ap.add_argument("--shadow", action="store_true",
                    help="run everything on the real poses and log every command it would send, sending none "
                         "(HEARTBEAT and parameter reads only): for a hand-held or manually flown vehicle")
    ap.add_argument("--plan-start-realtime", type=float, metavar="UNIX_S",
                    help="(shadow) the CLOCK_REALTIME instant the plan starts at (default: at once), e.g. to "
                         "line a replay of recorded poses up with the run that recorded them")
    ap.add_argument("--plan-start-pose", metavar="X,Y,Z,YAW",
                    help="(shadow) the pose the plan starts from (default: where the first poses put the vehicle); "
                         "with --plan-start-realtime, the recorded run's own plan")
    ap.add_argument("--settle", type=float, default=4.0, help="hover at the start point before it [s]")
    ap.add_argument("--log", default="outer-loop.qblog", help="per-cycle log file")
    ap.add_argument("--seed", type=int, default=0, help="the law's random initialization (GRNN)")
    ap.add_argument("--stale-pose-s", type=float, default=STALE_POSE_S)
    ap.add_argument("--lost-pose-s", type=float, default=LOST_POSE_S)
    ap.add_argument("--link-timeout-s", type=float, default=0.5)
    ap.add_argument("--arm-timeout-s", type=float, default=30.0)
    ap.add_argument("--loop-jitter-s", type=float, default=0.0,
                    help="put each loop wake off by |N(0, this)| (an impairment file's process.loop_jitter_s)")
    ap.add_argument("--rt-priority", type=int, default=40, help="SCHED_FIFO priority to ask for (0 = do not)")
    ap.add_argument("--report", metavar="FILE", help="write the run's figures (timing, latencies, failsafes) as JSON")
    add_zenoh_args(ap, default_listen=())
    return ap


class OuterLoop:
    def __init__(self, args):
        self.args = args
        self.profile = load_vehicle_scale(args.profile)
        self.law = Law(args.gains or DEFAULT_GAINS[args.scheme], np.random.default_rng(args.seed))
        if self.law.name != args.scheme:
            raise FlightRefused(f"gain file {self.law.path} is for {self.law.name}, not {args.scheme}")
        self.trajectory = by_name(args.trajectory)
        self.keys = VehicleKeys(args.vehicle_id, args.key_prefix)
        self.session = open_session(client_flags_from_args(args))
        self.poses = PoseInput()
        self.sub = self.session.declare_subscriber(args.pose_key or self.keys.mocap_pose, self.poses.on_sample)
        self.pub_status = self.session.declare_publisher(self.keys.outer_loop_status)
        self.estimator = PoseEstimator(load_estimator())
        self.commander = Commander(args.vehicle, args.link_timeout_s)
        self.commander.read_only = args.shadow
        if (args.plan_start_realtime is not None or args.plan_start_pose) and not args.shadow:
            raise FlightRefused("--plan-start-realtime and --plan-start-pose are for --shadow runs")
        self.plan_start_pose = None
        if args.plan_start_pose:
            try:
                self.plan_start_pose = np.array([float(v) for v in args.plan_start_pose.split(",")])
            except ValueError:
                raise FlightRefused(f"--plan-start-pose {args.plan_start_pose!r}: four numbers X,Y,Z,YAW") from None
            if self.plan_start_pose.shape != (4,) or not np.all(np.isfinite(self.plan_start_pose)):
                raise FlightRefused(f"--plan-start-pose {args.plan_start_pose!r}: four finite numbers X,Y,Z,YAW")
        self.commander.idle = self._feed_poses
        self.stop_signal: str | None = None
        self.failsafe_events: dict[str, int] = {}
        self.in_out_us: deque = deque(maxlen=200_000)
        self.recent_in_out_us: deque = deque(maxlen=5000)   # the status's window, kept apart: no copy per status
        self.latest_seq = -1
        self.last_capture = -math.inf
        self.sent = 0
        self.final: dict = {}

    # -- before take-off ----------------------------------------------------------------------
    def prepare(self) -> None:
        # Compile (or load from numba's cache) the law and estimator kernels now, on throwaway copies,
        # so the first cycle of the loop does not stall for it.
        Law(self.law.path, np.random.default_rng(0)).step(np.zeros(STATE_SIZE), np.zeros(12), 1.0 / self.args.rate)
        warm = PoseEstimator(load_estimator())
        warm.update(0.0, np.zeros(4))
        warm.output(0.01)
        c = self.commander
        c.wait_vehicle(30.0)
        direct = self.law.command_kind != NORMALIZED
        if not self.args.shadow:   # a shadow run asks for nothing: it takes what the vehicle streams anyway
            # The direct laws close their attitude loop on ATTITUDE; the others only need enough traffic
            # to notice a silent vehicle (--link-timeout-s): every message parsed costs the loop time.
            c.request_stream("ATTITUDE", 500.0 if direct else 20.0)
            c.request_stream("EXTENDED_SYS_STATE", 4.0)
        wanted = ["WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "ANGLE_MAX", *SCALE_PARAMS, *(DIRECT_PARAMS if direct else ())]
        p = c.read_params(wanted)
        for need in ("WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "ANGLE_MAX"):
            if need not in p:
                raise FlightRefused(f"the vehicle did not report {need}: cannot scale the thrust/tilt command")
        prof = self.profile.values
        scale = CommandScale(**{k: prof["command_scale"][k] for k in
                                ("pitch_max_rad", "roll_max_rad", "climb_max_m_s", "yaw_rate_max_rad_s")})
        for name, mine in zip(SCALE_PARAMS, (scale.pitch_max_rad, scale.roll_max_rad, scale.climb_max_m_s,
                                             scale.yaw_rate_max_rad_s)):
            if name in p and abs(p[name] - mine) > 1e-4 * max(1.0, abs(mine)):
                raise FlightRefused(f"the vehicle's {name} = {p[name]:.6g} but profile {self.profile.path} says "
                                    f"{mine:.6g}: the command scale disagrees, refusing to fly")
        tilt = min(math.radians(p["ANGLE_MAX"] / 100.0), prof["limits"]["tilt_max_rad"])
        self.encoder = NormalizedEncoder(scale, ClimbScale(p["WPNAV_SPEED_UP"] / 100.0, p["WPNAV_SPEED_DN"] / 100.0),
                                         tilt)
        if direct:
            missing = [n for n in DIRECT_PARAMS if n not in p]
            if missing or p["QB_DIRECT_ENABLE"] != 1:
                raise FlightRefused(f"{self.law.name.upper()} needs direct thrust/torque (SET_ACTUATOR_CONTROL_TARGET)"
                                    f": the vehicle reports {', '.join(missing) or 'QB_DIRECT_ENABLE = 0'}")
            self.direct_scale = DirectScale(p["QB_DIR_F_MAX"], (p["QB_DIR_TRP_MAX"],) * 2 + (p["QB_DIR_TY_MAX"],))
        # The first poses: where the vehicle rests is where the plan starts.
        t_end = time.monotonic() + 10.0
        while time.monotonic() < t_end and self.estimator.mem.meta[1] == 0.0:
            c.send_heartbeat_if_due()
            c.poll()
            self._feed_poses()
            time.sleep(0.02)
        est, age = self.estimator.output(time.time())
        if not math.isfinite(age):
            raise TimeoutError(f"no mocap pose on {self.args.pose_key or self.keys.mocap_pose} within 10 s")
        self.start_w = est[0:4].copy() if self.plan_start_pose is None else self.plan_start_pose
        self.encoder.reset_yaw(float(self.start_w[3]))
        if self.args.shadow:
            print(f"outer-loop: SHADOW run, nothing is sent; {self.law.name.upper()}:{self.law.gain_set} on "
                  f"{self.trajectory.name}; start ({', '.join(f'{v:.2f}' for v in self.start_w)})", flush=True)
            return
        c.set_mode(GUIDED_NOGPS)
        attempts = c.arm(self.args.arm_timeout_s)
        print(f"outer-loop: armed after {attempts} attempt(s); {self.law.name.upper()}:{self.law.gain_set} on "
              f"{self.trajectory.name}; start ({', '.join(f'{v:.2f}' for v in self.start_w)})", flush=True)

    def _feed_poses(self) -> None:
        for capture, pose, seq, _ in self.poses.take():
            if self.estimator.update(capture, np.array(pose)):
                self.latest_seq = seq
                self.last_capture = capture

    # -- the loop --------------------------------------------------------------------------------
    def fly(self) -> int:
        args = self.args
        plan = FlightPlan(self.trajectory, self.start_w, args.duration, args.settle)
        log = FlightLogWriter(args.log, {"scheme": self.law.name, "gain_set": self.law.gain_set,
                                         "trajectory": self.trajectory.name, "rate_hz": args.rate,
                                         "track_start_s": plan.track_start_s, "duration_s": args.duration,
                                         "phases": PHASES, "failsafes": FAILSAFES, "shadow": args.shadow})
        sched = request_realtime(args.rt_priority or None)
        # The Zenoh callback thread needs the GIL to hand over a pose: let it in sooner than Python's 5 ms.
        sys.setswitchinterval(2e-4)
        period_ns = int(round(1e9 / args.rate))
        clock = DeadlineClock(period_ns, jitter_s=args.loop_jitter_s,
                              rng=np.random.default_rng([args.seed, LOOP_JITTER_STREAM]))
        t_plan0 = clock.start_ns
        if args.plan_start_realtime is not None:   # shadow: the plan's zero on the realtime clock
            t_plan0 -= int(round((time.time() - args.plan_start_realtime) * 1e9))
        state = np.zeros(STATE_SIZE)
        direct = self.law.command_kind != NORMALIZED
        last_ns = clock.start_ns
        landing_since = None
        seen_guided = False
        taken_over = None     # why, once someone else has the vehicle: one last log row, then stop
        next_land_command = 0.0
        next_status = 0.0
        c = self.commander
        row = log.row
        try:
            while True:
                clock.wait()
                t0 = monotonic_ns()
                dt = min(5.0, max(0.5, (t0 - last_ns) / period_ns)) / args.rate
                last_ns = t0
                c.send_heartbeat_if_due()
                c.poll()
                c.check_link()
                # Someone else (the safety pilot's mode switch, a ground station) took the vehicle out of
                # GUIDED_NOGPS: its setpoints are no longer ours to send. The mode we set is confirmed by a
                # heartbeat first, so the one still showing the old mode does not count.
                if c.custom_mode == GUIDED_NOGPS:
                    seen_guided = True
                elif seen_guided and c.custom_mode != LAND_MODE and taken_over is None and not args.shadow:
                    taken_over = f"the vehicle left GUIDED_NOGPS (now mode {c.custom_mode})"
                self._feed_poses()
                now = time.time()
                est, age = self.estimator.output(now)
                t = (t0 - t_plan0) / 1e9
                phase = plan.phase(t) if t >= 0.0 else WAIT
                failsafe = "none"
                if taken_over is not None:
                    failsafe = "mode_changed"
                elif self.stop_signal:
                    phase, failsafe = LAND, "signal"
                elif age > args.lost_pose_s:
                    phase, failsafe = LAND, "pose_lost"
                if args.shadow and phase == LAND:    # a shadow run ends at the landing: not ours to fly
                    self._count(failsafe if failsafe != "none" else "planned_land")
                    break
                if taken_over is not None or phase == WAIT:
                    # nothing runs or is sent: taken over (this cycle logged, then stop) or before the plan's zero
                    if taken_over is not None:
                        self._count(failsafe)
                    kind, values, ref_now = -1, (0.0, 0.0, 0.0, 0.0), _NO_REFERENCE
                elif phase == LAND:
                    mono = time.monotonic()
                    if landing_since is None:
                        landing_since = mono
                        self._count(failsafe if failsafe != "none" else "planned_land")
                    if not c.armed:
                        break
                    if mono - landing_since > LAND_WAIT_S:
                        raise VehicleLost(f"still armed {LAND_WAIT_S:g} s after LAND")
                    if mono >= next_land_command and c.custom_mode != LAND_MODE:
                        c.land()   # repeated each second until the heartbeat says LAND: a command can be lost
                        next_land_command = mono + 1.0
                    kind, values = -1, (0.0, 0.0, 0.0, 0.0)
                    ref_now = _NO_REFERENCE
                else:
                    ref = ref_now = plan.reference(t)
                    state[0:8] = est
                    if direct:   # only the direct-torque laws close an attitude loop here
                        att = c.attitude_w()
                        if att is not None:
                            state[8:14] = att
                    cmd = self.law.step(state, ref, dt)
                    stale = age > args.stale_pose_s
                    gap = c.telemetry_gap() and not args.shadow   # a shadow run asks for no telemetry
                    if stale or not cmd.valid or (gap and direct):
                        failsafe = "stale_pose" if stale else "invalid_command" if not cmd.valid else "telemetry_gap"
                        self._count(failsafe)
                        kind, values = self._send_level()
                    else:
                        if gap:
                            failsafe = "telemetry_gap"
                            self._count(failsafe)
                        kind, values = self._send(cmd)
                t_out = monotonic_ns()
                self.in_out_us.append((t_out - t0) / 1e3)
                self.recent_in_out_us.append(self.in_out_us[-1])
                row[:] = (t, plan.trajectory_time(t), now, PHASES.index(phase), *est, *ref_now[0:4], kind,
                          *values, age * 1e3 if math.isfinite(age) else -1.0, self.latest_seq,
                          (t_out - t0) / 1e3, (t0 - clock.deadline_ns(clock.tick)) / 1e3,
                          FAILSAFES.index(failsafe))
                log.write()
                if taken_over is not None:
                    raise ModeTakenOver(taken_over)
                if t >= next_status:
                    next_status = t + 0.2
                    self._status(phase, failsafe, est, ref_now, clock, sched)
        finally:
            log.close()
            self.final = {"timing": clock.stats.summary(), "scheduling": sched.describe()}
        self._status("done", "none", est, np.zeros(12), clock, sched)
        return 0

    def _send(self, cmd) -> tuple[int, tuple]:
        """Encode and send (in shadow: encode only, so the encoder's state runs as it would)."""
        try:
            if cmd.kind == NORMALIZED:
                msg = self.encoder.encode(cmd.values, 1.0 / self.args.rate)
                if not self.args.shadow:
                    self.commander.send_attitude_target(msg)
            else:
                controls = encode_direct(cmd.values, self.direct_scale)
                if not self.args.shadow:
                    self.commander.send_direct(controls)
        except NonFiniteCommand:
            self._count("invalid_command")
            return self._send_level()
        self.sent += not self.args.shadow
        return cmd.kind, tuple(float(v) for v in cmd.values)

    def _send_level(self) -> tuple[int, tuple]:
        level = self.encoder.level()
        if not self.args.shadow:
            self.commander.send_attitude_target(level)
        return -2, (0.0, 0.0, 0.0, 0.0)

    def _count(self, what: str) -> None:
        if self.failsafe_events.get(what, 0) == 0:
            print(f"outer-loop: failsafe {what}", file=sys.stderr, flush=True)
        self.failsafe_events[what] = self.failsafe_events.get(what, 0) + 1

    def _status(self, phase, failsafe, est, ref, clock, sched) -> None:
        status = {"phase": phase, "failsafe": failsafe, "armed": self.commander.armed,
                  "mode": self.commander.custom_mode, "estimate": [float(v) for v in est],
                  "reference": [float(v) for v in ref[0:4]], "sent": self.sent,
                  "failsafe_events": self.failsafe_events, "poses": self.poses.counters(),
                  "estimator_rejected": self.estimator.rejected,
                  "timing": clock.stats.summary() | {"in_out_us": percentiles(self.recent_in_out_us)},
                  "scheduling": sched.describe()}
        self.pub_status.put(json.dumps(status).encode())

    def close(self) -> None:
        self.commander.close()
        try:
            self.sub.undeclare()
            self.session.close()
        except Exception:  # noqa: BLE001 - closing a session whose peer died must not mask the exit code
            pass


class ModeTakenOver(RuntimeError):
    """The vehicle left the mode this process flies it in."""


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        loop = OuterLoop(args)
    except (FlightRefused, ValueError, OSError) as e:
        print(f"outer-loop: {e}", file=sys.stderr)
        return 2

    on_stop_signals(lambda name: setattr(loop, "stop_signal", name))
    code = 0
    try:
        loop.prepare()
        code = loop.fly()
        t = loop.final["timing"]["lateness_us"]
        print(f"outer-loop: landed and disarmed; {loop.final['scheduling']}; lateness p99 {t['p99']:.0f} us; "
              f"in->out p99 {percentiles(loop.in_out_us)['p99']:.0f} us; failsafes {loop.failsafe_events or 'none'}; "
              f"poses {loop.poses.counters()}", flush=True)
    except (FlightRefused, Refused) as e:
        print(f"outer-loop: refusing to fly: {e}", file=sys.stderr)
        code = 2
    except VehicleLost as e:
        print(f"outer-loop: vehicle lost: {e}; stopped commanding", file=sys.stderr)
        code = 3
    except TimeoutError as e:
        print(f"outer-loop: {e}", file=sys.stderr)
        code = 4
    except ModeTakenOver as e:
        print(f"outer-loop: {e}; stopped commanding", file=sys.stderr)
        code = 5
    finally:
        loop.close()
        if args.report:
            Path(args.report).write_text(json.dumps(loop.final | {
                "exit_code": code, "sent": loop.sent, "failsafe_events": loop.failsafe_events,
                "poses": loop.poses.counters(), "in_out_us": percentiles(loop.in_out_us),
                "publish_to_decode_ms": percentiles(loop.poses.transport_ms)}, indent=2))
    return code


if __name__ == "__main__":
    sys.exit(main())
