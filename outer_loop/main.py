"""`outer-loop --scheme grnn`: fly a vehicle from Zenoh mocap poses over MAVLink: sitl, a real ArduCopter or PX4.

Wiring around tested parts: poses (outer_loop.pose_input) -> estimator ->
flight plan (take-off, settle, trajectory, hold, land) -> law -> command
encoding (bridge.command_encoding) -> MAVLink (outer_loop.commander), on a
fixed-rate loop with absolute deadlines (bridge.realtime). What each cycle
does - its phase, its failsafe, what it sends - is decided in one place,
outer_loop.cycle.decide (the batch loop flies the same function); its table
of facts and priorities is the reference. In short:
- newest pose older than --stale-pose-s: level, zero climb, yaw held (alarm);
- pose age not finite, negative or older than --lost-pose-s: LAND;
- the poses move in a way the vehicle's own accelerometer (SCALED_IMU) says
  it did not (outer_loop.inertial_check): the pose stream is refused from
  then on, so the pose goes stale and lost as above;
- vehicle silent for --link-timeout-s (a telemetry gap): the normalized laws
  fly on (they need only the poses), the direct laws get the level setpoint;
- a parameter the command encoding or a failsafe depends on changes
  (PARAM_VALUE from anyone: WPNAV_SPEED_UP/DN, ANGLE_MAX, GUID_OPTIONS, the
  scale; GUID_TIMEOUT, LAND_SPEED, MAV_GCS_SYSID, MAV_OPTIONS and ArduCopter's
  FS_* set): LAND, exit 7;
- the autopilot reports a target (ATTITUDE_TARGET) this process did not send
  (outer_loop.target_watch: another commander): LAND, exit 9;
- down on the floor after the take-off, the reference above it: LAND, exit 10;
- the vehicle disarmed by someone else: stop commanding, exit 6;
- the vehicle taken out of its flown mode (ArduCopter's GUIDED_NOGPS, PX4's OFFBOARD) for
  anything but its landing mode (the safety pilot's switch, PX4's offboard-loss fallback):
  stop commanding, exit 5;
- the vehicle's heartbeat gone for 3 s or its TCP link closed: stop
  commanding (the vehicle's GUID_TIMEOUT levels it), exit 3;
- SIGINT/SIGTERM: LAND, wait for the disarm, exit 0;
- a law output that is not finite is never sent: the level setpoint is;
- anything unexpected after arming: the level setpoint and LAND are sent
  before the process exits 8.
The vehicle's heartbeat names its autopilot (bridge.autopilot_dialect); a PX4
is flown in OFFBOARD with collective thrust (the climb loop closed here,
bridge.px4_attitude_target), its setpoints streamed before the switch and
while it arms, and its parameters (MPC_THR_HOVER, the tilt and climb limits,
COM_OF_LOSS_T and the offboard-loss action) read and watched as ArduCopter's are.
Every flag is checked before anything connects (bridge.cli; exit 2), and
everything that can fail - the vehicle, its parameters, the poses, the log
file - is checked or opened before arming. Each cycle goes to the log
(outer_loop.flight_log; a SIGKILL loses at most that cycle); a status JSON
goes to Zenoh at 5 Hz. Exit codes: 0 flown, 2 refused to fly (flags,
parameters, poses, arming), 3 vehicle lost, 4 no poses, 5 mode taken over,
6 disarmed by someone else, 7 a parameter changed under it (landed),
8 failed after arming (level + LAND sent), 9 another commander (landed),
10 floor contact (landed).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import traceback
from collections import deque
from pathlib import Path

import numpy as np

from bridge import cli, mavlink_signing, plan_epoch
from bridge.actuator_target import DirectScale
from bridge.attitude_target import AttitudeTarget, ClimbScale
from bridge.autopilot_dialect import PX4, UnknownAutopilot
from bridge.command_encoding import CommandScale, NormalizedEncoder
from bridge.px4_attitude_target import ThrustClimb
from bridge.identities import SYSTEM_IDS
from bridge.keys import VehicleKeys, default_vehicle_id
from bridge.vehicle_profile import VehicleProfile, load_profile
from bridge.kernel_watch import KernelWatch, OverrunWarning, entry_point
from bridge.clock import SYSTEM
from bridge.realtime import (LOOP_JITTER_STREAM, DeadlineClock, add_cpu_latency_arg, aligned_start_ns,
                             on_stop_signals, percentiles, request_realtime)
from bridge.zenoh_session import add_zenoh_args, client_flags_from_args, declare_ring_subscriber, open_session
from outer_loop.commander import Commander, Refused, VehicleLost
from outer_loop.cycle import (DISARMED, DONE, EXIT_DISARMED, EXIT_FAILED_AFTER_ARMING, EXIT_FLOWN,
                              EXIT_MODE_TAKEN, EXIT_NO_POSES, EXIT_REFUSED, EXIT_VEHICLE_LOST, FOREIGN_COMMAND,
                              LAND_NOW, LAW, LEVEL, LOST_POSE_S, MODE_CHANGED, NO_ALARM, NONE, PARAM_CHANGED,
                              STALE_POSE_S, STOP, exit_code)
from outer_loop.cycle_step import (ACTION, FAILSAFE, FLAGS, INVALID_ENCODING, OUT_SIZE as CYCLE_OUT_SIZE, PHASE, SENT,
                                   SENT_CLIMB, SENT_LEVEL, SENT_NOTHING, cycle_step)
from outer_loop.estimator import PoseEstimator, load_estimator
from bridge.live_view import LiveFeed, LiveViewError, add_foxglove_args
from outer_loop.flight_log import COLUMNS as LOG_COLUMNS, FAILSAFES, PHASES, FlightLogWriter, read_log
from outer_loop.flight_plan import TAKEOFF_TIMEOUT_S, FlightPlan
from outer_loop.inertial_check import InertialCheck
from outer_loop.laws import DIRECT, LAWS, NORMALIZED, Law, NotFlownHere, gains_for
from outer_loop.laws.dispatch import slots
from outer_loop.laws.common import STATE_SIZE
from outer_loop.pose_input import RING as POSE_RING, PoseInput
from outer_loop import identify
from outer_loop.rehearsal import rehearse
from outer_loop.references import TrajectoryError, by_name, check_feasible
from outer_loop.target_watch import TargetWatch, window_for

SCHEMES = tuple(sorted(LAWS))
SCALE_PARAMS = ("QB_PITCH_MAX", "QB_ROLL_MAX", "QB_CLIMB_MAX", "QB_YAWRATE_MAX")
DIRECT_PARAMS = ("QB_DIRECT_ENABLE", "QB_DIR_F_MAX", "QB_DIR_TRP_MAX", "QB_DIR_TY_MAX")
# The parameters the normalized command's meaning depends on (watched in flight: a change lands the vehicle).
ENCODING_PARAMS = ("WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "ANGLE_MAX", "GUID_OPTIONS")
# The parameters the failsafes depend on, watched too: how long the last setpoint runs without us, how fast a
# landing comes down, who counts as the ground station and whether anyone else is refused (sitl has these) ...
FAILSAFE_PARAMS = ("GUID_TIMEOUT", "LAND_SPEED", "MAV_GCS_SYSID", "MAV_OPTIONS")
# ... and ArduCopter's own failsafes (the run-book sets them; a vehicle without one of them is not refused for
# it, its absence only costs the read's time-out)
ARDUCOPTER_FAILSAFE_PARAMS = ("FS_THR_ENABLE", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_EKF_ACTION", "FS_CRASH_CHECK",
                              "FS_OPTIONS", "FENCE_ENABLE", "FENCE_ALT_MAX")
# PX4's (sitl.px4_params): the hover thrust its collective thrust is normalized to and the limits the encoder
# clamps to; then its offboard-loss failsafe and its landing, watched as ArduCopter's failsafes are
PX4_ENCODING_PARAMS = ("MPC_THR_HOVER", "MPC_TILTMAX_AIR", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN")
PX4_FAILSAFE_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_LAND", "MPC_LAND_SPEED", "NAV_DLL_ACT")
# COM_OBL_RC_ACT's fallbacks that keep a vehicle without an outer loop in the air or land it (Position, Altitude,
# Land, Hold); the others drop it (Manual with no pilot's throttle, Terminate, Disarm) or fly it far away (Return
# climbs to RTL_RETURN_ALT): a PX4 set to one of them is refused before arming
PX4_SAFE_OFFBOARD_LOSS = {0: "Position", 1: "Altitude", 4: "Land", 5: "Hold"}
# PX4 enters OFFBOARD only while setpoints arrive: this long of them first, one each period (and on through the
# switch and the arming, from the commander's waits)
OFFBOARD_STREAM_S = 1.0
OFFBOARD_STREAM_PERIOD_S = 0.05
ABSENT_PARAM_WAIT_S = 1.0
GUID_OPTIONS_THRUST_IS_THRUST = 1 << 3
LAND_WAIT_S = 30.0
START_POSES = 10            # consistent poses needed before arming
IMU_RATE_HZ = 50.0          # SCALED_IMU (and ATTITUDE with it) for the inertial check
INERTIAL_READINGS = 100     # accelerometer readings at rest before the bias is taken (2 s at 50 Hz) ...
INERTIAL_WAIT_S = 6.0       # ... waited for at most this long
START_POSE_TIMEOUT_S = 10.0
CLOCK_POSES = 30            # poses the clock offset is measured over (--pose-clock stream): the fastest arrival


class FlightRefused(RuntimeError):
    pass


AUTO_PROFILE = "auto"
QBALL_PROFILE, ARDUCOPTER_PROFILE, PX4_PROFILE = "qball2", "arducopter_quad", "px4_quad"


def default_gains(profile: VehicleProfile, scheme: str) -> str:
    """outer_loop.laws.gains_for, refused as the process refuses (FlightRefused)."""
    try:
        return gains_for(profile, scheme)
    except NotFlownHere as e:
        raise FlightRefused(str(e)) from None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="outer-loop", description=__doc__.splitlines()[0])
    ap.add_argument("--scheme", choices=SCHEMES, default="grnn")
    ap.add_argument("--gains", help="gain file or name (default: the one the vehicle profile names for the scheme)")
    ap.add_argument("--gains-from-another-vehicle", action="store_true",
                    help="fly a gain set whose `vehicle` is another profile than the one flown (refused otherwise)")
    ap.add_argument("--trajectory", default="lemniscate",
                    help="lemniscate, circle, hover, slow_circle, or a trajectory file (.toml or .csv: docs/MODEL.md)")
    ap.add_argument("--source-system", type=cli.integer(1, 255), default=SYSTEM_IDS["outer-loop"],
                    help="MAVLink system id (default %(default)s): the vehicle's MAV_GCS_SYSID, so that its "
                         "ground-station failsafe lands it when this program's heartbeat stops")
    ap.add_argument("--mavlink", default="tcp:127.0.0.1:5760", type=cli.mavlink_url,
                    help="pymavlink URL of the vehicle's MAVLink link")
    ap.add_argument("--vehicle", default=AUTO_PROFILE,
                    help="vehicle profile (its command scale, limits and gain sets): a name in bridge/vehicles or a file;"
                         f" {AUTO_PROFILE} (default): {PX4_PROFILE} if its heartbeat says PX4, {QBALL_PROFILE} if it "
                         f"reports the QBall's QB_* command scale, else {ARDUCOPTER_PROFILE}")
    ap.add_argument("--pose-key", type=cli.key_expr, help="Zenoh key of the poses (default: the vehicle id's mocap key)")
    ap.add_argument("--pose-source", type=cli.integer(0, 2**32 - 1),
                    help="the source id poses must carry (default: the first one seen; any other is refused)")
    ap.add_argument("--pose-clock", choices=("host", "stream"), default="host",
                    help="host: the pose source stamps on this host's clock (the same host, or PTP/NTP-synchronized); "
                         "stream: measure the offset from the stream before arming (the fastest arrival - publish "
                         "time) and judge every pose's age with it")
    ap.add_argument("--pose-clock-offset-s", type=cli.number(-1e6, 1e6), default=0.0,
                    help="(--pose-clock host) add this to every capture time to put it on this host's clock")
    ap.add_argument("--vehicle-id", type=cli.key_chunk,
                    help="Zenoh vehicle id (default qball2_0, every program's default and sitl's instance 0, "
                         "whatever the profile: bridge.keys.default_vehicle_id)")
    ap.add_argument("--key-prefix", type=cli.key_chunk, default="qball")
    ap.add_argument("--rate", type=cli.number(50.0, 2000.0),
                    help="controller rate [Hz] (default: the vehicle profile's outer_loop.rate_hz)")
    ap.add_argument("--duration", type=cli.number(0.0, 3600.0, above=True), default=35.0,
                    help="trajectory length [s]")
    ap.add_argument("--shadow", action="store_true",
                    help="run everything on the real poses and log every command it would send, sending none "
                         "(HEARTBEAT and parameter reads only): for a hand-held or manually flown vehicle")
    ap.add_argument("--plan-start-realtime", type=cli.number(0.0, 1e11), metavar="UNIX_S",
                    help="(shadow) the CLOCK_REALTIME instant the plan starts at (default: at once), e.g. to "
                         "line a replay of recorded poses up with the run that recorded them")
    ap.add_argument("--plan-start-pose", metavar="X,Y,Z,YAW", type=cli.numbers(4, "--plan-start-pose", -1e4, 1e4),
                    help="(shadow) the pose the plan starts from (default: where the first poses put the vehicle); "
                         "with --plan-start-realtime, the recorded run's own plan")
    ap.add_argument("--takeoff-timeout-s", type=cli.number(1.0, 600.0), default=TAKEOFF_TIMEOUT_S,
                    help="land if the vehicle has not reached the start point this long after the plan began")
    ap.add_argument("--identify", metavar="FILE", type=cli.out_file,
                    help="hover, add small doublets in pitch, roll and climb rate (outer_loop.identify), land, and "
                         "write the autopilot's measured lean and climb lags and lift-off delay to FILE (TOML)")
    ap.add_argument("--settle", type=cli.number(0.0, 600.0), default=4.0, help="hover at the start point before it [s]")
    ap.add_argument("--log", default="outer-loop.qblog", type=cli.out_file, help="per-cycle log file")
    add_foxglove_args(ap, "the flight (outer_loop.flight_view's channels)")
    ap.add_argument("--foxglove-rate", type=cli.number(1.0, 500.0), default=50.0,
                    help="records a second the live view gets [Hz] (the log keeps every cycle's)")
    ap.add_argument("--seed", type=cli.integer(0, 2**63 - 1), default=0, help="the law's random initialization (GRNN)")
    ap.add_argument("--no-inertial-check", action="store_true",
                    help="fly without comparing the poses with the vehicle's accelerometer (SCALED_IMU; "
                         "outer_loop.inertial_check): for an autopilot that does not send it")
    ap.add_argument("--stale-pose-s", type=cli.number(0.0, 10.0, above=True), default=STALE_POSE_S)
    ap.add_argument("--lost-pose-s", type=cli.number(0.0, 30.0, above=True), default=LOST_POSE_S)
    ap.add_argument("--link-timeout-s", type=cli.number(0.0, 10.0, above=True), default=0.5)
    ap.add_argument("--arm-timeout-s", type=cli.number(0.0, 600.0, above=True), default=30.0)
    ap.add_argument("--align-to-poses", type=cli.number(0.0, 0.1), metavar="OFFSET_S",
                    help="wake each cycle OFFSET_S after the pose stream's capture grid (a simulated vehicle's "
                         "steps, when --rate is its rate): sitl's tick publishes the step's poses, the cycle "
                         "answers and its command reaches the next tick, whatever phase the two processes "
                         "started at (live-experiment uses it; default: the cycle's phase is wherever it starts)")
    ap.add_argument("--loop-jitter-s", type=cli.number(0.0, 0.1), default=0.0,
                    help="put each loop wake off by |N(0, this)| (an impairment file's process.loop_jitter_s)")
    ap.add_argument("--rt-priority", type=cli.integer(0, 99), default=40, help="SCHED_FIFO priority to ask for (0 = do not)")
    add_cpu_latency_arg(ap)
    ap.add_argument("--report", metavar="FILE", type=cli.out_file,
                    help="at exit, write the run's numbers as JSON: exit code, timing and latency percentiles, "
                         "failsafes, pose counters, kernels compiled in the loop (no plots)")
    mavlink_signing.key_file_arg(ap, "outer-loop")
    add_zenoh_args(ap, default_listen=())
    return ap


def parse_args(argv=None) -> argparse.Namespace:
    """The flags, each checked, and the checks between them (argparse's error: a message and exit 2)."""
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.stale_pose_s >= args.lost_pose_s:
        ap.error(f"--stale-pose-s ({args.stale_pose_s:g}) must be below --lost-pose-s ({args.lost_pose_s:g})")
    if (args.plan_start_realtime is not None or args.plan_start_pose) and not args.shadow:
        ap.error("--plan-start-realtime and --plan-start-pose are for --shadow runs")
    if args.log == args.report:
        ap.error("--log and --report must be different files")
    if args.identify:
        if LAWS[args.scheme].command_kind != NORMALIZED or args.shadow:
            ap.error("--identify flies a normalized law (ecpd or grnn), not in --shadow")
        # a hover at the start point, with the excitation, then land
        args.trajectory, args.duration = "hover", identify.EXCITATION_S + 1.0
    return args


class OuterLoop:
    """The process's parts, built from its flags. `clock`, `session` and `connect` are where the lockstep
    pipeline (tools.flights.lockstep) joins it: a simulated clock, an in-process session and a MAVLink connection
    maker (see Commander); by default the host's clock, a Zenoh session from the flags and --mavlink."""

    def __init__(self, args, clock=SYSTEM, session=None, connect=None):
        self.args = args
        self.clock = clock
        key = mavlink_signing.key_from_args(args)
        self.profile = self.law = self.estimator = self.target_watch = self.inertial = None
        self.direct_scale: DirectScale | None = None   # the vehicle's, for a direct law (_build_encoding)
        if args.vehicle != AUTO_PROFILE:     # else: once the vehicle's parameters have told which
            self._configure(load_profile(args.vehicle))
        self.trajectory = by_name(args.trajectory)
        self.keys = VehicleKeys(args.vehicle_id or default_vehicle_id(), args.key_prefix)
        self.poses = PoseInput(args.pose_source, max_age_s=args.lost_pose_s, clock_offset_s=args.pose_clock_offset_s,
                               measure_clock=args.pose_clock == "stream")
        self.session = session if session is not None else open_session(client_flags_from_args(args))
        # Poses wait in a ring inside zenoh (no Python per sample); the loop takes a bounded number each cycle.
        self.sub = declare_ring_subscriber(self.session, args.pose_key or self.keys.mocap_pose, POSE_RING)
        self.pub_status = self.session.declare_publisher(self.keys.outer_loop_status)
        # The trajectory's zero, for a simulator timing its scenario's events from it (bridge.plan_epoch);
        # a shadow run flies no plan of its own and announces none.
        self.pub_plan = None if args.shadow else self.session.declare_publisher(self.keys.outer_loop_plan)
        self.plan_id = int.from_bytes(os.urandom(4), "little")
        self.commander = Commander(args.mavlink, args.link_timeout_s, args.source_system, signing_key=key,
                                   clock=clock, connect=connect)
        self.commander.read_only = args.shadow
        self.plan_start_pose = None if not args.plan_start_pose else np.array(args.plan_start_pose)
        self.commander.idle = self._idle
        self.offboard_setpoint: AttitudeTarget | None = None   # streamed from the waits before OFFBOARD (PX4)
        self._next_offboard_s = 0.0
        self.stop_signal: str | None = None
        self.failsafe_events: dict[str, int] = {}
        self.in_out_us: deque = deque(maxlen=200_000)
        self.recent_in_out_us: deque = deque(maxlen=5000)   # the status's window, kept apart: no copy per status
        self.latest_seq = -1
        self.last_capture_s: float | None = None   # the newest accepted pose's capture time (realtime clock)
        self.sent = 0
        self.armed_by_us = False
        self.log: FlightLogWriter | None = None
        self.view: LiveFeed | None = None
        self.final: dict = {}

    def _configure(self, profile: VehicleProfile) -> None:
        """The profile, the law and the estimator it implies."""
        self.profile = profile
        if self.args.rate is None:   # the rate the profile flies (and its gain sets were analysed) at
            self.args.rate = float(profile.values["outer_loop"]["rate_hz"])
        # The scheme's refusal on this vehicle holds whatever --gains says; --gains only picks the set.
        profile_gains = default_gains(profile, self.args.scheme)
        self.law = Law(self.args.gains or profile_gains, np.random.default_rng(self.args.seed))
        if self.law.name != self.args.scheme:
            raise FlightRefused(f"gain file {self.law.path} is for {self.law.name}, not {self.args.scheme}")
        if self.law.vehicle != profile.name and not self.args.gains_from_another_vehicle:
            raise FlightRefused(f"gain set {self.law.gain_set} was tuned for the vehicle profile {self.law.vehicle}, "
                                f"not {profile.name}: fly one tuned for it, or pass --gains-from-another-vehicle "
                                "to fly it anyway")
        self.estimator = PoseEstimator(load_estimator(profile=profile.values))
        self.target_watch = TargetWatch(window_for(profile.values["embedded"]["input_tc_s"]),
                                        profile.values["outer_loop"]["target_thrust_is_sent"])

    def _detect_profile(self) -> VehicleProfile:
        """--vehicle auto: PX4 from its heartbeat; the QBall's embedded controller reports its QB_* command scale,
        ArduCopter has none."""
        if self.commander.dialect is PX4:
            name = PX4_PROFILE
        elif SCALE_PARAMS[0] in self.commander.read_params([SCALE_PARAMS[0]], 3.0):
            name = QBALL_PROFILE
        else:
            name = ARDUCOPTER_PROFILE
        self._say(f"profile {name} (from the vehicle's parameters)")
        return load_profile(name)

    # -- before take-off: everything that can fail fails here, before arming ---------------------
    def prepare(self) -> None:
        c = self.commander
        try:
            dialect = c.wait_vehicle(30.0)
        except UnknownAutopilot as e:
            raise FlightRefused(str(e)) from None
        if self.profile is None:
            self._configure(self._detect_profile())
        if (dialect is PX4) != (self.profile.autopilot == "px4"):
            raise FlightRefused(f"the vehicle's heartbeat says {dialect.name}, but profile {self.profile.path} "
                                f"describes a vehicle with autopilot = {self.profile.autopilot!r}: its responses and "
                                "gain sets are another vehicle's")
        direct = self.law.command_kind != NORMALIZED
        if not self.args.shadow:   # a shadow run asks for nothing: it takes what the vehicle streams anyway
            # The direct laws close their attitude loop on ATTITUDE; the others only need enough traffic
            # to notice a silent vehicle (--link-timeout-s): every message parsed costs the loop time.
            # The inertial check pairs each SCALED_IMU with an ATTITUDE of its instant: both at IMU_RATE_HZ.
            inertial = not self.args.no_inertial_check
            c.request_stream("ATTITUDE", 500.0 if direct else 100.0 if self.args.identify else
                             IMU_RATE_HZ if inertial else 20.0)
            if inertial:
                c.request_stream("SCALED_IMU", IMU_RATE_HZ)
                # readings gather from now on (the parameter reads, the start poses): the bias is taken from
                # them at rest once the start poses are in, before arming
                self.inertial = InertialCheck(self.profile.values["body"]["gravity_m_s2"], self.profile.inertial_scales)
            c.request_stream("EXTENDED_SYS_STATE", 4.0)
            if not direct:   # what the autopilot flies, for the command watch (outer_loop.target_watch)
                c.request_stream("ATTITUDE_TARGET", 20.0)
        self._build_encoding(direct)
        self._wait_start_poses()
        self.start_w = est_start = self.estimator.output(self.clock.time())[0][0:4].copy()
        if self.inertial is not None:
            self.inertial.floor_z = float(est_start[2])   # where it rests is the floor
            # here, while the poses are being taken: after the rehearsal below, the ring would hold a second of
            # poses too old to use
            self._calibrate_inertial()
        if self.plan_start_pose is not None:
            self.start_w = self.plan_start_pose
        self.encoder.reset_yaw(float(self.start_w[3]))
        self.plan = FlightPlan(self.trajectory, self.start_w, self.args.duration, self.args.settle,
                               takeoff_timeout_s=self.args.takeoff_timeout_s, climb_request=not direct,
                               liftoff_ramp_m_s2=self.profile.values["outer_loop"]["liftoff_climb_ramp_m_s2"])
        # Compile (or load from numba's cache) every kernel the cycle can call, on throwaway copies, so that
        # the loop never stalls for it (outer_loop.rehearsal; the loop's kernel watch checks it did).
        rehearse(self.law, self.estimator, self.plan, self.encoder, self.enc_direct(), self.args.rate)
        self._open_log()
        where = ", ".join(f"{v:.2f}" for v in est_start)
        if self.args.shadow:
            print(f"outer-loop: SHADOW run, nothing is sent; {self.law.name.upper()}:{self.law.gain_set} on "
                  f"{self.trajectory.name}; start ({where})", flush=True)
            return
        if dialect is PX4:   # OFFBOARD needs its setpoints first: level, yaw held, no thrust (it rests on the floor)
            self.offboard_setpoint = self.encoder.idle()
            c.wait(OFFBOARD_STREAM_S)
        c.set_mode(dialect.flown_mode)
        attempts = c.arm(self.args.arm_timeout_s)
        self.armed_by_us = True
        # From here on a change of any parameter the encoding was built on is a failsafe.
        c.watch(self.flown_params)
        print(f"outer-loop: armed after {attempts} attempt(s); {self.law.name.upper()}:{self.law.gain_set} on "
              f"{self.trajectory.name}; start ({where})", flush=True)

    def _open_log(self) -> None:
        """The flight log, before arming: a device without room for the whole flight's records, or one the
        header cannot be written to, is a refusal (in flight a failed write only stops the log)."""
        args, plan = self.args, self.plan
        flight_s = args.takeoff_timeout_s + plan.settle_s + plan.duration_s + plan.hold_s + LAND_WAIT_S
        need = int(args.rate * flight_s) * 8 * len(LOG_COLUMNS)
        path = Path(args.log).resolve()
        if not path.exists() or path.is_file():   # (a device, /dev/null say, has no room to measure)
            try:
                st = os.statvfs(path.parent)
            except OSError as e:
                raise FlightRefused(f"cannot check the room for the log in {path.parent}: {e.strerror or e}") from None
            free = st.f_bavail * st.f_frsize
            if free < need:
                raise FlightRefused(f"no room for the log: {free / 1e6:.1f} MB free in {path.parent}, the flight's "
                                    f"{flight_s:.0f} s at {args.rate:g} Hz need {need / 1e6:.1f} MB")
        try:
            self.log = FlightLogWriter(args.log, {
                "scheme": self.law.name, "gain_set": self.law.gain_set, "trajectory": self.trajectory.name,
                "rate_hz": args.rate, "takeoff": "closed on the measured position", "duration_s": args.duration,
                "phases": PHASES, "failsafes": FAILSAFES, "shadow": args.shadow}, on_failure=self._say)
        except OSError as e:
            raise FlightRefused(f"cannot write the log {args.log}: {e.strerror or e}") from None
        if args.foxglove is not None:   # like the log: a view that cannot start is a refusal, before arming
            try:
                self.view = LiveFeed("outer_loop.flight_view", {"columns": LOG_COLUMNS, "name": "outer-loop"},
                                     args.foxglove_host, args.foxglove, every=round(args.rate / args.foxglove_rate),
                                     on_failure=self._say)
            except (LiveViewError, OSError) as e:
                raise FlightRefused(str(e)) from None
            self._say(f"live view for Foxglove on {self.view.url}")

    def _idle(self) -> None:
        """While the commander waits: the poses drained, and PX4's setpoints streamed until the loop sends its own."""
        self._drain_poses()
        if self.offboard_setpoint is not None and self.clock.monotonic() >= self._next_offboard_s:
            self._next_offboard_s = self.clock.monotonic() + OFFBOARD_STREAM_PERIOD_S
            self.commander.send_attitude_target(self.offboard_setpoint)

    def _command_scale(self) -> CommandScale:
        """The profile's command scale (7)-(10), once the trajectory is checked within its limits."""
        prof = self.profile.values
        try:   # the trajectory within the vehicle's limits, before anything is armed
            check_feasible(self.trajectory, prof["limits"], self.args.duration)
        except TrajectoryError as e:
            raise FlightRefused(str(e)) from None
        return CommandScale(**{k: prof["command_scale"][k] for k in
                               ("pitch_max_rad", "roll_max_rad", "climb_max_m_s", "yaw_rate_max_rad_s")})

    def _build_px4_encoding(self) -> None:
        """PX4's: collective thrust on its MPC_THR_HOVER, closing the climb loop of the profile's tau here; the tilt
        and climb limits its own (MPC_*), the climb limits checked against the profile's."""
        c, prof = self.commander, self.profile.values
        p = c.read_params([*PX4_ENCODING_PARAMS, *PX4_FAILSAFE_PARAMS])
        for need in (*PX4_ENCODING_PARAMS, "COM_OF_LOSS_T"):
            if need not in p:
                raise FlightRefused(f"the vehicle did not report {need}: cannot scale the thrust/tilt command")
        lim = prof["limits"]
        self._check_analysed(p, {"MPC_Z_VEL_MAX_UP": lim["climb_up_max_m_s"], "MPC_Z_VEL_MAX_DN": lim["climb_down_max_m_s"]})
        if not 0.1 <= p["MPC_THR_HOVER"] <= 0.8:
            raise FlightRefused(f"the vehicle's MPC_THR_HOVER = {p['MPC_THR_HOVER']:g}: outside PX4's own 0.1..0.8")
        action = p.get("COM_OBL_RC_ACT")
        if action is None or int(action) not in PX4_SAFE_OFFBOARD_LOSS:
            raise FlightRefused(f"the vehicle's COM_OBL_RC_ACT = {action}: when this outer loop's setpoints stop, PX4 "
                                "would not hold or land it; set one of " + ", ".join(
                                    f"{k} ({v})" for k, v in PX4_SAFE_OFFBOARD_LOSS.items()))
        if not p["COM_OF_LOSS_T"] > 0:
            raise FlightRefused(f"the vehicle's COM_OF_LOSS_T = {p['COM_OF_LOSS_T']:g}: OFFBOARD could never be "
                                "entered (its setpoints count as lost at once)")
        scale = self._command_scale()
        tilt = min(math.radians(p["MPC_TILTMAX_AIR"]), lim["tilt_max_rad"])
        climb = ThrustClimb(p["MPC_THR_HOVER"], prof["embedded"]["tau_climb_s"], prof["body"]["gravity_m_s2"])
        self.encoder = NormalizedEncoder(scale, ClimbScale(p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]), tilt,
                                         thrust_climb=climb)
        self.flown_params = dict(p)
        self._say(f"PX4: hover thrust {p['MPC_THR_HOVER']:g}, offboard loss after {p['COM_OF_LOSS_T']:g} s -> "
                  f"{PX4_SAFE_OFFBOARD_LOSS[int(action)]} (COM_OBL_RC_ACT {int(action)})")

    def _build_encoding(self, direct: bool) -> None:
        """The command encoding from the vehicle's parameters, each checked against the profile."""
        if self.commander.dialect is PX4:
            self._build_px4_encoding()
            return
        wanted = [*ENCODING_PARAMS, *SCALE_PARAMS, *(DIRECT_PARAMS if direct else ())]
        p = self.commander.read_params(wanted)
        for need in ENCODING_PARAMS:
            if need not in p:
                raise FlightRefused(f"the vehicle did not report {need}: cannot scale the thrust/tilt command")
        if int(p["GUID_OPTIONS"]) & GUID_OPTIONS_THRUST_IS_THRUST:
            raise FlightRefused(f"GUID_OPTIONS = {int(p['GUID_OPTIONS'])} has bit 3 set (thrust is collective thrust):"
                                " this outer loop sends thrust as a climb rate; clear the bit")
        for name in ("WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "ANGLE_MAX"):
            if not p[name] > 0:
                raise FlightRefused(f"the vehicle's {name} = {p[name]:g}: must be positive to scale the command")
        prof = self.profile.values
        self._check_profile_params(p, prof)
        scale = self._command_scale()
        for name, mine in zip(SCALE_PARAMS, (scale.pitch_max_rad, scale.roll_max_rad, scale.climb_max_m_s,
                                             scale.yaw_rate_max_rad_s), strict=True):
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
        arducopter = prof["vertical"] is not None
        extra = [n for n in FAILSAFE_PARAMS + (ARDUCOPTER_FAILSAFE_PARAMS if arducopter else ()) if n not in p]
        p.update(self.commander.read_params(extra, ABSENT_PARAM_WAIT_S))
        self.flown_params = dict(p)

    def enc_direct(self) -> np.ndarray:
        """The vehicle's direct full scale (thrust [N], roll, pitch, yaw torque [N m]) as the cycle kernel takes
        it (ones for a normalized law, which never encodes controls)."""
        ds = self.direct_scale
        return np.array([ds.thrust_max_n, *ds.torque_max_nm] if ds is not None else [1.0] * 4, dtype=float)

    def _check_profile_params(self, p: dict, prof: dict) -> None:
        """The vehicle's parameters the profile's figures (and the gain sets analysed on them) depend on.

        ANGLE_MAX is absorbed (the encoder clamps to the smaller tilt); the climb limits, the climb's
        acceleration limit and the attitude input shaping shape the responses the gains were analysed for,
        so a mismatch is refused."""
        lim = prof["limits"]
        wanted = {"WPNAV_SPEED_UP": lim["climb_up_max_m_s"] * 100.0,
                  "WPNAV_SPEED_DN": lim["climb_down_max_m_s"] * 100.0}
        if prof["vertical"] is not None:
            wanted["WPNAV_ACCEL_Z"] = prof["vertical"]["accel_max_m_s2"] * 100.0
        if prof["embedded"]["input_tc_s"] > 0:   # ArduCopter's attitude input shaping: most of its lean lag
            wanted["ATC_INPUT_TC"] = prof["embedded"]["input_tc_s"]
        self._check_analysed(p, wanted)

    def _check_analysed(self, p: dict, wanted: dict[str, float]) -> None:
        """Each parameter in `wanted` (read now if not in p) within 1 % of the value the profile was analysed for."""
        path = self.profile.path
        unread = [n for n in wanted if n not in p]
        if unread:
            p.update(self.commander.read_params(unread))
        for name, value in wanted.items():
            if name not in p:
                raise FlightRefused(f"the vehicle did not report {name}, which profile {path} depends on")
            if abs(p[name] - value) > 0.01 * value:
                raise FlightRefused(f"the vehicle's {name} = {p[name]:g} but profile {path} was analysed for "
                                    f"{value:g}: set it, or fly a profile identified with it (outer-loop --identify)")

    def _wait_start_poses(self) -> None:
        """The first poses: enough of them, consistent with each other (where the vehicle rests is where the
        plan starts; a stream the innovation gate already refuses at rest is not one to take off on)."""
        t_end = self.clock.monotonic() + START_POSE_TIMEOUT_S
        c = self.commander
        poses = self.poses
        while self.clock.monotonic() < t_end and poses.accepted < START_POSES:
            c.send_heartbeat_if_due()
            c.poll()
            self._feed_poses()
            if not poses.clock_locked and poses.clock_samples >= CLOCK_POSES:
                self._say(f"pose clock offset measured from the stream: {poses.lock_clock() * 1e3:+.1f} ms")
            # While measuring, take each pose as it arrives: its arrival is when it is taken from the ring.
            self.clock.sleep(0.02 if poses.clock_locked else 0.001)
        key = self.args.pose_key or self.keys.mocap_pose
        if poses.accepted == 0:
            refused = poses.counters()["rejected"]
            ahead = -poses.clock_offset_measured_s
            why = (f"; the source's clock runs {ahead:.3f} s ahead of this host's, measured from the stream: "
                   "synchronize the clocks, or fly with --pose-clock stream") if ahead > poses.future_s else ""
            raise TimeoutError(f"no usable mocap pose on {key} within {START_POSE_TIMEOUT_S:g} s"
                               + (f" (refused: {refused})" if refused else "") + why)
        gated = self.estimator.refusals["innovation_gate"]
        if self.poses.accepted < START_POSES or gated:
            raise FlightRefused(f"the pose stream on {key} is not fit to take off on: {self.poses.accepted} poses "
                                f"passed the checks, {gated} refused by the innovation gate at rest "
                                f"({self.poses.counters()['rejected'] or 'no other refusals'})")

    def _calibrate_inertial(self) -> None:
        """The accelerometer's bias at rest, before arming; a vehicle that sends no SCALED_IMU, or whose
        accelerometer disagrees with gravity at rest, is refused (outer_loop.inertial_check)."""
        check = self.inertial
        t_end = self.clock.monotonic() + INERTIAL_WAIT_S
        while check.readings < INERTIAL_READINGS and self.clock.monotonic() < t_end:
            self.commander.send_heartbeat_if_due()
            self.commander.poll()
            self._feed_poses()
            self.clock.sleep(0.02)
        try:
            bias = check.calibrate()
        except ValueError as e:
            raise FlightRefused(f"{e}; or fly with --no-inertial-check") from None
        self._say(f"accelerometer bias at rest {np.round(bias, 3).tolist()} m/s^2 (FLU), from {check.readings} "
                  "readings: the poses are checked against it from take-off on")

    def _drain_poses(self) -> None:
        """While waiting on the vehicle (parameters, ACKs, arming retries): the whole ring. The bounded
        per-cycle take is the loop's protection against a flood, and a ring left full is 64 old poses.
        Before the profile (and so the estimator) is known, poses are still taken, checked and counted,
        then dropped: they are stale by the time the flight starts anyway."""
        if self.estimator is None:
            self.poses.take(self.sub.try_recv, self.clock.time(), limit=POSE_RING)
        else:
            self._feed_poses(POSE_RING)

    def _feed_poses(self, limit: int | None = None) -> None:
        check = self.inertial
        if check is not None:
            for t_rx, boot_s, f, eta in self.commander.imu_readings():
                check.add_reading(check.local_time(boot_s, t_rx), f, eta)
        for capture, pose, seq in self.poses.take(self.sub.try_recv, self.clock.time(), limit=limit):
            if self.estimator.update(capture, np.array(pose)):
                self.latest_seq = seq
                self.last_capture_s = capture
                if check is not None:
                    check.add_pose(capture, pose)
        if check is not None and check.check() is not None:
            self.poses.refuse_stream(check.failed_why)   # said once; a refused stream stays refused

    # -- the loop --------------------------------------------------------------------------------
    def fly(self) -> int:
        args, plan, c = self.args, self.plan, self.commander
        # From the first cycle the loop's own setpoints stream; the waits after it stream none (a PX4 whose
        # landing was not taken falls back from OFFBOARD on its own, instead of flying an idle thrust)
        self.offboard_setpoint = None
        sched = request_realtime(args.rt_priority or None, args.cpu_latency_us)
        period_ns = int(round(1e9 / args.rate))
        start_ns = None
        if args.align_to_poses is not None and self.last_capture_s is not None:
            now_ns = self.clock.monotonic_ns()
            capture_ns = now_ns - int(round((self.clock.time() - self.last_capture_s) * 1e9))
            start_ns = aligned_start_ns(now_ns, capture_ns, period_ns, int(round(args.align_to_poses * 1e9)))
        clock = DeadlineClock(period_ns, start_ns=start_ns, jitter_s=args.loop_jitter_s,
                              rng=np.random.default_rng([args.seed, LOOP_JITTER_STREAM]), clock=self.clock)
        timebase = self.clock
        t_plan0 = clock.start_ns
        if args.plan_start_realtime is not None:   # shadow: the plan's zero on the realtime clock
            t_plan0 -= int(round((timebase.time() - args.plan_start_realtime) * 1e9))
        plan0_realtime = timebase.time() - (timebase.monotonic_ns() - t_plan0) / 1e9
        next_plan_put = 0.0
        state = np.zeros(STATE_SIZE)
        direct = self.law.command_kind != NORMALIZED
        last_ns = clock.start_ns
        landing_cause, landing_since = -1, 0.0
        seen_guided = False
        flown_mode, land_mode = c.dialect.flown_mode, c.dialect.land_mode   # the vehicle's (bridge.autopilot_dialect)
        next_land_command = 0.0
        next_status = 0.0
        est = np.zeros(8)
        # What the cycle kernel works on: the law as the compiled dispatch takes it, the encoder's own arrays.
        law_id, law_gains, law_mem = slots(self.law)
        enc = self.encoder
        enc_direct = self.enc_direct()
        extra, ref_now, cmd, values = np.zeros(3), np.zeros(12), np.zeros(4), np.zeros(4)
        out = np.zeros(CYCLE_OUT_SIZE, dtype=np.int64)
        step = None   # cycle_step's compiled specialization, taken at the first cycle
        row = self.log.row
        overruns = OverrunWarning("outer-loop", KernelWatch(("outer_loop", "bridge")))
        code = EXIT_FLOWN
        try:
            while True:
                clock.wait()
                t0 = timebase.monotonic_ns()
                dt = min(5.0, max(0.5, (t0 - last_ns) / period_ns)) / args.rate
                last_ns = t0
                c.send_heartbeat_if_due()
                c.poll()
                c.check_link()
                # The mode we set is confirmed by a heartbeat first, so the one still showing the old mode does
                # not count as someone else's switch; LAND is ours (or the vehicle's own failsafe's).
                seen_guided |= c.custom_mode == flown_mode
                taken_over = seen_guided and c.custom_mode not in (flown_mode, land_mode)
                self._feed_poses()
                now = timebase.time()
                est, age = self.estimator.output(now)
                t = (t0 - t_plan0) / 1e9
                state[0:8] = est
                if direct:   # only the direct-torque laws close an attitude loop here
                    att = c.attitude_w()
                    if att is not None:
                        state[8:14] = att
                if args.identify and t >= 0.0 and plan.phase(t) == "track":
                    extra[:] = identify.excitation(plan.trajectory_time(t))
                else:
                    extra[:] = 0.0
                # The cycle, the one kernel the batch flight flies too (outer_loop.cycle_step).
                # (every scalar of the type outer_loop.rehearsal compiled it for; its compiled specialization
                # called directly, bridge.kernel_watch.entry_point)
                cycle_args = (law_id, law_gains, law_mem, self.law.command_kind, plan.data, self.trajectory, float(t),
                              float(dt), 1.0 / args.rate, state, float(age), float(args.stale_pose_s),
                              float(args.lost_pose_s), bool(c.telemetry_gap()), bool(c.armed), int(landing_cause),
                              bool(taken_over), int(self._alarm(landing_cause)), self.stop_signal is not None,
                              bool(args.shadow), enc.scale_array, enc_direct, enc.yaw, extra, ref_now, cmd, values,
                              enc.fields, enc.asked, out)
                if step is None:
                    step = entry_point(cycle_step, cycle_args)
                step(*cycle_args)
                phase, failsafe, action, kind = int(out[PHASE]), int(out[FAILSAFE]), int(out[ACTION]), int(out[SENT])
                if action == LAND_NOW:
                    mono = timebase.monotonic()
                    if landing_cause < 0:
                        landing_cause, landing_since = failsafe, mono
                        self._count(FAILSAFES[failsafe])
                        if failsafe == PARAM_CHANGED:
                            self._say(f"parameters changed under the flight: {c.changed_params}; landing")
                        elif failsafe == FOREIGN_COMMAND:
                            heard = dict(c.others_heard) or "none besides the vehicle"
                            self._say(f"the autopilot flies a target this process did not send "
                                      f"({self.target_watch.alarm.describe()}): another commander? systems "
                                      f"heard on this link: {heard}; landing")
                    if mono - landing_since > LAND_WAIT_S:
                        raise VehicleLost(f"still armed {LAND_WAIT_S:g} s after LAND")
                    if mono >= next_land_command and c.custom_mode != land_mode:
                        c.land()   # repeated each second until the heartbeat says LAND: a command can be lost
                        next_land_command = mono + 1.0
                elif failsafe != NONE and action in (LEVEL, LAW, STOP) and (action != STOP or landing_cause < 0):
                    self._count(FAILSAFES[failsafe])
                if out[FLAGS] & INVALID_ENCODING:
                    self._count("invalid_command")
                if kind != SENT_NOTHING and not args.shadow:
                    if kind == DIRECT:
                        c.send_direct(enc.fields)
                    else:
                        c.send_attitude_target(AttitudeTarget.of_fields(enc.type_mask, enc.fields))
                    self.sent += kind != SENT_LEVEL
                    if kind != DIRECT:
                        self.target_watch.sent(t0 / 1e9, float(enc.asked[0]), float(enc.asked[1]),
                                               float(enc.fields[7]))
                t_out = timebase.monotonic_ns()
                overruns.check(t_out - t0, t_out, lambda p=phase, t=t: f"in {PHASES[p]} at plan time {t:.3f} s")
                self.in_out_us.append((t_out - t0) / 1e3)
                self.recent_in_out_us.append(self.in_out_us[-1])
                sent = enc.sent if kind in (NORMALIZED, SENT_LEVEL, SENT_CLIMB) else (0.0, 0.0, 0.0)
                att = c.attitude_w() if args.identify else None   # logged for the identification only
                row[:] = (t, plan.trajectory_time(t), now, phase, *est, *ref_now[0:4], kind,
                          *values, age * 1e3 if math.isfinite(age) else -1.0, self.latest_seq,
                          (t_out - t0) / 1e3, (t0 - clock.deadline_ns(clock.tick)) / 1e3, failsafe,
                          *sent, *((att[0], att[1]) if att is not None else (0.0, 0.0)))
                self.log.write()
                if self.view is not None:
                    self.view.offer(row)
                if action in (STOP, DONE):
                    code = exit_code(action, failsafe)
                    if failsafe == MODE_CHANGED:
                        raise ModeTakenOver(f"the vehicle left {c.dialect.mode_name(flown_mode)} (now "
                                            f"{c.dialect.mode_name(c.custom_mode)})")
                    if failsafe == DISARMED:
                        raise Disarmed("the vehicle was disarmed by someone else while flying")
                    break
                if t >= next_status:
                    next_status = t + 0.2
                    self._status(PHASES[phase], FAILSAFES[failsafe], est, ref_now, clock, sched)
                if self.pub_plan is not None and t >= next_plan_put:
                    next_plan_put = t + 1.0   # again each second, for a simulator that joins late
                    c.send_plan_binding(self.plan_id)   # whose plan it is, over MAVLink, from arming on
                    if plan.track_start_s is not None:
                        self.pub_plan.put(plan_epoch.encode(plan_epoch.PlanEpoch(
                            plan0_realtime + plan.track_start_s, self.plan_id)))
        finally:
            self.log.close()
            self.final = {"timing": clock.stats.summary() | overruns.summary(), "scheduling": sched.describe()}
            if self.view is not None:
                self.final["live_view"] = self.view.close()
        self._status("done", "none", est, np.zeros(12), clock, sched)
        return code

    def _alarm(self, landing_cause: int) -> int:
        """The watches' alarm for this cycle (outer_loop.cycle.decide's `alarm`): a parameter changed, or the
        autopilot flying a target we did not send. Reports are judged only while we fly it in our mode."""
        c = self.commander
        reports = c.reported_targets_w()
        if landing_cause < 0 and c.custom_mode == c.dialect.flown_mode:
            for report in reports:
                self.target_watch.reported(*report)
            self.target_watch.confirm(c.last_heartbeat, True)
        else:
            self.target_watch.clear()
        if c.changed_params:
            return PARAM_CHANGED
        return FOREIGN_COMMAND if self.target_watch.alarm is not None else NO_ALARM

    def emergency_land(self, why: str) -> None:
        """After arming, on anything unexpected: the level setpoint, then LAND, a few times (a frame can be
        lost); never raises (it runs while another exception is on its way out)."""
        self._say(f"FAILED after arming ({why}): sending level and LAND")
        c = self.commander
        for _ in range(3):
            try:
                c.send_attitude_target(self.encoder.level())
                c.land()
            except Exception:  # noqa: BLE001 - best effort on a link that may itself be the failure
                return
            self.clock.sleep(0.05)

    def _say(self, text: str) -> None:
        print(f"outer-loop: {text}", file=sys.stderr, flush=True)

    def _count(self, what: str) -> None:
        if self.failsafe_events.get(what, 0) == 0:
            self._say(f"failsafe {what}")
        self.failsafe_events[what] = self.failsafe_events.get(what, 0) + 1

    def _status(self, phase, failsafe, est, ref, clock, sched) -> None:
        status = {"phase": phase, "failsafe": failsafe, "armed": self.commander.armed,
                  "mode": self.commander.custom_mode, "estimate": [float(v) for v in est],
                  "reference": [float(v) for v in ref[0:4]], "sent": self.sent,
                  "failsafe_events": self.failsafe_events, "poses": self.poses.counters(),
                  "estimator_rejected": self.estimator.refusals,
                  "timing": clock.stats.summary() | {"in_out_us": percentiles(self.recent_in_out_us)},
                  "scheduling": sched.describe()}
        self.pub_status.put(json.dumps(status).encode())

    def write_identification(self, path: str) -> None:
        """outer-loop --identify: the fits of this flight's log, written as TOML (and printed)."""
        _, log = read_log(self.args.log)
        found = identify.analyse(log, self.args.rate)
        found["parameters"] = {k: self.flown_params[k] for k in sorted(self.flown_params)}
        found["profile"] = self.profile.path
        Path(path).write_text(identify.to_toml(found))
        print(f"outer-loop: identified lean lag {found['lean_lag_s']:.3f} s, climb lag {found['climb_lag_s']:.3f} s, "
              f"lift-off delay {found['liftoff_delay_s']:.2f} s -> {path}", flush=True)

    def close(self) -> None:
        if self.view is not None:
            self.view.close()
        self.commander.close()
        try:
            self.sub.undeclare()
            self.session.close()
        except Exception:  # noqa: BLE001 - closing a session whose peer died must not mask the exit code
            pass


class ModeTakenOver(RuntimeError):
    """The vehicle left the mode this process flies it in."""


class Disarmed(RuntimeError):
    """The vehicle was disarmed while this process flew it (not by its own landing)."""


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        loop = OuterLoop(args)
    except (FlightRefused, *cli.SETUP_ERRORS) as e:
        print(f"outer-loop: {e}", file=sys.stderr)
        return EXIT_REFUSED

    on_stop_signals(lambda name: setattr(loop, "stop_signal", name))
    # The Zenoh callback thread needs the GIL to hand over a status put: let it in sooner than Python's 5 ms.
    sys.setswitchinterval(2e-4)
    return run(loop)


def run(loop: OuterLoop) -> int:
    """Prepare, arm, fly, land; every way that can end mapped to its exit code (the module's docstring);
    the loop closed and its report written whatever happened."""
    args = loop.args
    code = EXIT_FLOWN
    try:
        loop.prepare()
        code = loop.fly()
        if args.identify and code == EXIT_FLOWN:
            loop.write_identification(args.identify)
        t = loop.final["timing"]["lateness_us"]
        print(f"outer-loop: landed and disarmed; {loop.final['scheduling']}; lateness p99 {t['p99']:.0f} us; "
              f"in->out p99 {percentiles(loop.in_out_us)['p99']:.0f} us; failsafes {loop.failsafe_events or 'none'}; "
              f"poses {loop.poses.counters()}", flush=True)
    except (FlightRefused, Refused) as e:
        print(f"outer-loop: refusing to fly: {e}", file=sys.stderr)
        code = EXIT_REFUSED
    except VehicleLost as e:
        print(f"outer-loop: vehicle lost: {e}; stopped commanding", file=sys.stderr)
        code = EXIT_VEHICLE_LOST
    except TimeoutError as e:
        print(f"outer-loop: {e}", file=sys.stderr)
        code = EXIT_NO_POSES
    except ModeTakenOver as e:
        print(f"outer-loop: {e}; stopped commanding", file=sys.stderr)
        code = EXIT_MODE_TAKEN
    except Disarmed as e:
        print(f"outer-loop: {e}; stopped commanding", file=sys.stderr)
        code = EXIT_DISARMED
    except Exception as e:  # noqa: BLE001 - anything else: if the vehicle is ours and armed, level and land it
        traceback.print_exc()
        if loop.armed_by_us and not args.shadow:
            loop.emergency_land(f"{type(e).__name__}: {e}")
            code = EXIT_FAILED_AFTER_ARMING
        else:
            print(f"outer-loop: failed before arming: {type(e).__name__}: {e}", file=sys.stderr)
            code = EXIT_REFUSED
    finally:
        loop.close()
        if args.report:
            Path(args.report).write_text(json.dumps(loop.final | {
                "exit_code": code, "sent": loop.sent, "failsafe_events": loop.failsafe_events,
                "poses": loop.poses.counters(),
                "estimator_refusals": loop.estimator.refusals if loop.estimator is not None else {},
                "refused_frames": loop.commander.refused_frames,
                "log": {} if loop.log is None else {"records": loop.log.records, "failed": loop.log.failed,
                                                    "dropped": loop.log.dropped},
                "target_watch": loop.target_watch.counters() if loop.target_watch is not None else {},
                "inertial_check": (loop.inertial.counters() | {"unpaired": loop.commander.unpaired_imu}
                                   if loop.inertial is not None else {}),
                "other_systems_heard": {str(k): v for k, v in loop.commander.others_heard.items()},
                "in_out_us": percentiles(loop.in_out_us),
                "publish_to_decode_ms": percentiles(loop.poses.transport_ms)}, indent=2))
    return code


if __name__ == "__main__":
    sys.exit(main())
