"""One batch flight: the live flight's stand-in, the vehicle, its sensors and an outer-loop law in one compiled loop.

The loop wires the same pure pieces the live processes use (sitl's rigid body,
embedded controller, mixer, floor and disturbances; outer_loop's estimator,
flight plan, reference, cycle decision and law kernels) with the sensor timing
emulated, and flies the live flight:
- the vehicle rests disarmed on the floor at `start_w` (sitl's --start) for
  `preflight_s` (the live pair's boot, parameter reads and arming), then the
  outer loop's plan (outer_loop.flight_plan) takes it off, settles, flies the
  trajectory, holds and lands, each cycle decided by outer_loop.cycle.decide
  as the live process decides it (a stale pose gets the level setpoint, a lost
  one ends the flight as LAND would: status POSE_LOST);
- the vehicle (sitl.vehicle.vehicle_step: IMU, embedded controller, mixer,
  rigid body by RK4 with `substeps` per step) steps at the profile's rate (500 Hz);
- motion capture captures the true pose every 1/rate s, adds noise, and
  delivers it `latency` later (or drops it), to the estimator;
- the outer loop runs every `control_divider` physics steps on the estimate
  predicted to now, and its command takes the live command path, compiled:
  outer-loop's encoder (bridge.command_encoding: the lean clamp, its own yaw
  target, the climb as thrust), the wire's float32 fields, the command link's
  delay or loss (an impairment file's `command` link; none by default), then
  the vehicle's decoding (bridge.attitude_target, bridge.actuator_target) and
  sitl's autopilot: disarmed until the plan starts, GUID_TIMEOUT's hold, the
  guided translator (sitl.guided_target: the yaw target, the altitude hold)
  and, on an ArduCopter-class profile, its take-off gate and vertical
  controller (sitl.vertical_controller);
- both links are the one delay line (bridge.delay_line) the mocap emulator
  and the live impairment relay use.
Not flown here: ground-station traffic, parameter reads, the live process's
own scheduling (tools.flights.lockstep flies the real programs for that) and the
landing detector's disarm (the flight ends when LAND takes over).
The log's time `t` is the trajectory's own (negative before it starts), so a
window such as 10-35 s is the live run's; `t_sim` is the simulation's.

A seed fixes every random draw: gusts, IMU noise and mocap draws from the
streams sitl spawns from it, in sitl's order and blocks; the GRNN's initial
weights from the generator outer-loop seeds with it; impairments from streams
of their own. So a run repeats bit for bit, and the same seed flies the same
disturbances live and in batch.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from bridge.actuator_target import decode_controls
from bridge.attitude_target import (ACCEPTED as ATTITUDE_ACCEPTED, TARGET_SIZE, WIRE_SIZE, ClimbScale, decode_fields,
                                    to_wire_float32)
from bridge.command_encoding import CommandScale, scale_array
from bridge.delay_line import delay_pop, delay_push, new_delay_line
from bridge.frames import yaw_of_quat
from bridge.impairment import Impairment, LinkDrawStream, rate_capped
from bridge.kernel import kernel
from bridge.realtime import LOOP_JITTER_STREAM
from outer_loop.cycle import (FLOOR_CONTACT, HOLD, LAND_NOW, LOST_POSE_S, NO_ALARM, PLANNED_LAND, SETTLE, STALE_POSE,
                              STALE_POSE_S, WAIT)
from outer_loop.cycle_step import ACTION, FAILSAFE, FLAGS, LAW_INVALID, OUT_SIZE as CYCLE_OUT_SIZE, PHASE, SENT, \
    cycle_step
from outer_loop.estimator import (ACCEPTED, EstimatorParams, accel_bound, estimator_output, estimator_update,
                                  load_estimator, new_memory)
from outer_loop.flight_plan import HOLD_S, TAKEOFF_TIMEOUT_S, new_plan, plan_start, plan_takeoff_failed, \
    trajectory_time
from outer_loop.laws import Law
from outer_loop.laws.common import DIRECT as DIRECT_KIND, NORMALIZED, STATE_SIZE
from outer_loop.laws.dispatch import adapted_norm, slots
from outer_loop.references import Reference
from sitl.guided_target import GS_SIZE, NO_VERTICAL, armed_step, guided_hold, guided_set, setpoint_timed_out
from sitl.lift_limit import vehicle_too_heavy
from sitl.mocap_emulator import NEED_DRAWS, POSE_SIZE, capture_frames, frame_due
from sitl.params import ParamStore, climb_scale, direct_scale, vehicle_params
from sitl.rigid_body import euler_angles, hover_state
from sitl.scenario import Scenario
from sitl.sensors import IMU_NOISE_COLS, STEP_BLOCK, MocapDraws, draw_mocap_frames, imu_noise_rows, imu_noise_scale
from sitl.vehicle import DIRECT, new_scratch, vehicle_step_on_floor
from sitl.vehicle_profile import VehicleProfile
from sitl.vertical_controller import new_vertical_state, vertical_controller_of
from sitl.wind import DrydenWind, gust_series

# Log columns (one row every `log_divider` steps).
LOG_COLUMNS = (
    "t",
    "x", "y", "z", "psi",                 # truth, W [m], [rad]
    "x_d", "y_d", "z_d", "psi_d",         # reference
    "phi", "theta",                       # truth attitude [rad]
    "u0", "u1", "u2", "u3",               # outer-loop command (u, or F and tau when direct)
    "F", "tau_x", "tau_y", "tau_z",       # thrust [N] and body torques [N m] asked of the rotors
    "x_hat", "y_hat", "z_hat", "psi_hat",  # the estimator's output
    "t_sim",                              # simulation time [s] (t is the trajectory's own)
    "phase",                              # the outer loop's (outer_loop.cycle's numbers; WAIT before the plan)
    "adapted_norm",                       # the law's adapted parameters' norm (outer_loop.laws.contract; 0: none)
)
COL = {name: i for i, name in enumerate(LOG_COLUMNS)}

# Counter slots returned by the loop.
# floor_contact_steps: steps resting on the floor after the take-off (settle to hold): the flight touched down.
COUNTERS = ("frames_captured", "frames_dropped", "frames_delivered", "frames_rejected",
            "commands_invalid", "control_steps", "commands_lost", "stale_pose_cycles", "floor_contact_steps")
# POSE_LOST: the outer loop's LAND failsafe took over (outer_loop.cycle); TAKEOFF_FAILED: the vehicle had not
# reached the trajectory's start when the take-off timed out, and the plan landed it; FLOOR_CONTACT_LANDED: the
# cycle's floor-contact failsafe (outer_loop.flight_plan.plan_floor_contact) landed it.
DONE, DIVERGED, POSE_LOST, TAKEOFF_FAILED, FLOOR_CONTACT_LANDED = 1, 2, 3, 4, 5


class FlightRefusedBeforeArming(ValueError):
    """What sitl's pre-arm checks would refuse (a vehicle too heavy to hold): not flown."""


DIVERGENCE_M = 10.0  # a position error this large (or a non-finite state) ends the run

# What a command-link sample carries (cmd_kind): SET_ATTITUDE_TARGET's fields, or the actuator controls.
_WIRE_ATTITUDE, _WIRE_CONTROLS = 0, 1


@kernel
def _fly(law_id, law_gains, law_mem, command_kind,
         plant, ep, dp, est_params, est_mem, ref, plan, start_w, preflight_s, events_on_trajectory,
         enc_scale, enc_direct, veh_climb, veh_direct, yaw_tc_s, guid_timeout_s, thrust_max_n, vp,
         x, n_steps, dt, substeps, control_divider, log_divider, mocap_period,
         rng_wind, gust_a, gust_b, gust, wind_mean, rng_imu, imu_scale,
         mocap_latency, mocap_dropped, mocap_noise, cmd_delay, cmd_lost,
         stale_pose_s, lost_pose_s, pose_line, pose_capture, pose_values, cmd_line, cmd_kind, cmd_fields,
         s, w, log, counters):
    (est, r12, cmd, targets, meas, zero3, values, cycle_out, yaw_target, fields, asked,
     gs, target, decoded, vs, wrench, capture, pose_seq, imu_block, wind_block) = w
    direct_active = False
    last_arrival = np.nan   # the last setpoint's arrival (NaN: none yet)
    timed_out = False
    p_due, p_order, p_used, p_count = pose_line
    c_due, c_order, c_used, c_count = cmd_line
    n_frames = mocap_latency.shape[0]
    dt_control = dt * control_divider
    ground_z = x[2]
    landed = True
    started = False
    cycle = -1
    for i in range(n_steps):
        t = i * dt
        tp = t - preflight_s   # plan time: the plan starts once the vehicle is armed (live: prepare())
        # The true attitude at t, once: the autopilot's heading, the log's angles, the IMU's truth (the vehicle's
        # step reads it from s.eta: step_from_attitude).
        euler_angles(x, s.eta)
        psi = s.eta[2]

        # Motion capture (sitl's own kernel, sitl.mocap_emulator), then deliver what has arrived by now (in
        # arrival order): the position and the yaw of the pose's quaternion, as the live outer loop reads them.
        # (Called only when a frame is due: a call passes a dozen arrays, each reference-counted.)
        if capture[0] < n_frames and frame_due(capture[0], mocap_period, t):
            if capture_frames(capture[0], 0, t, x, mocap_period, mocap_latency, mocap_dropped, mocap_noise,
                              p_due, p_order, p_used, p_count, pose_capture, pose_seq, pose_values, True,
                              capture) == NEED_DRAWS:
                capture[0] = n_frames   # past the frames drawn (the flight is sized to need none): no more
            counters[0], counters[1] = capture[0], capture[1]
        while True:
            slot = delay_pop(p_due, p_order, p_used, t)
            if slot < 0:
                break
            counters[2] += 1
            p = pose_values[slot]
            meas[0], meas[1], meas[2] = p[0], p[1], p[2]
            meas[3] = yaw_of_quat(p[3], p[4], p[5], p[6])
            if estimator_update(est_params, est_mem, pose_capture[slot], meas) != ACCEPTED:
                counters[3] += 1

        # Outer loop: the live process's cycle (outer_loop.main), from the plan's start.
        phase = WAIT
        if tp >= 0.0 and i % control_divider == 0:
            cycle += 1
            counters[5] += 1
            age = estimator_output(est_mem, t, est)
            for k in range(6):   # the attitude the vehicle's IMU measured at its last step
                est[8 + k] = s.eta_meas[k]
            if not started:   # where the vehicle rests is where the plan starts
                for k in range(4):
                    start_w[k] = est[k]
                plan_start(plan, start_w, command_kind == NORMALIZED)
                yaw_target[0] = start_w[3]   # live: the encoder's yaw target starts at the start pose's
                started = True
            # The live process's cycle, the one kernel (outer_loop.cycle_step); the vehicle always armed and
            # in our mode here, its telemetry never silent.
            cycle_step(law_id, law_gains, law_mem, command_kind, plan, ref, tp, dt_control, dt_control, est, age,
                       stale_pose_s, lost_pose_s, False, True, -1, False, NO_ALARM, False, False,
                       enc_scale, enc_direct, yaw_target, zero3, r12, cmd, values, fields, asked, cycle_out)
            phase, failsafe = cycle_out[PHASE], cycle_out[FAILSAFE]
            if cycle_out[FLAGS] & LAW_INVALID:
                counters[4] += 1
            if cycle_out[ACTION] == LAND_NOW:   # LAND takes over: the flight is over (planned, or the pose was lost)
                if failsafe == FLOOR_CONTACT:
                    return i + 1, FLOOR_CONTACT_LANDED
                if failsafe != PLANNED_LAND:
                    return i + 1, POSE_LOST
                return i + 1, TAKEOFF_FAILED if plan_takeoff_failed(plan) else DONE
            if failsafe == STALE_POSE:
                counters[7] += 1
            # the wire (float32 fields), as outer-loop sends them
            wire = _WIRE_CONTROLS if cycle_out[SENT] == DIRECT_KIND else _WIRE_ATTITUDE
            to_wire_float32(fields)
            # The command link: the setpoint reaches the vehicle cmd_delay later, or never.
            slot = -1 if cmd_lost[cycle] else delay_push(c_due, c_order, c_used, c_count, t + cmd_delay[cycle])
            if slot < 0:
                counters[6] += 1
            else:
                cmd_kind[slot] = wire
                for k in range(WIRE_SIZE):
                    cmd_fields[slot, k] = fields[k]
        # The vehicle reads what has arrived by now, in arrival order, as sitl's MAVLink server does.
        while True:
            slot = delay_pop(c_due, c_order, c_used, t)
            if slot < 0:
                break
            last_arrival, timed_out = t, False
            if cmd_kind[slot] == _WIRE_CONTROLS:
                direct_active = decode_controls(cmd_fields[slot], veh_direct[0], veh_direct[1:4], wrench)
                if not direct_active:
                    guided_hold(gs)
            elif decode_fields(0, cmd_fields[slot], veh_climb[0], veh_climb[1], False,
                               decoded) == ATTITUDE_ACCEPTED:
                guided_set(gs, target, decoded)
                direct_active = False
            else:
                guided_hold(gs)
                direct_active = False
        # sitl's autopilot: disarmed before the plan, GUID_TIMEOUT's hold, then its one armed step
        # (sitl.guided_target.armed_step: direct controls, the take-off gate, the translator).
        if tp < 0.0:
            vehicle_kind = DIRECT
            for k in range(4):
                targets[k] = 0.0
        else:
            if not timed_out and setpoint_timed_out(t, last_arrival, guid_timeout_s):
                timed_out, direct_active = True, False
                guided_hold(gs)
            # armed at the plan's start: the take-off gate counts from there (plan time)
            vehicle_kind = armed_step(gs, target, vs, vp, ep.tilt_max_rad, thrust_max_n, False, 0.0, direct_active,
                                      wrench, tp, t, dt, psi, x[2], x[5], landed, yaw_tc_s, targets)

        row_index = i // log_divider if i % log_divider == 0 else -1
        if row_index >= 0:  # the state at t, before this step moves it
            row = log[row_index]
            row[0] = trajectory_time(plan, tp) if started else -plan.times[0]
            row[1], row[2], row[3], row[4] = x[0], x[1], x[2], s.eta[2]
            row[9], row[10] = s.eta[0], s.eta[1]
            for k in range(4):
                row[5 + k] = r12[k]
                row[11 + k] = cmd[k]
                row[19 + k] = est[k]
            row[23] = t
            row[24] = phase
            row[25] = adapted_norm(law_id, law_mem)

        # The scenario's events count from the trajectory's zero (as sitl times them from the plan's), or
        # from the simulation's (event_clock = "simulation").
        t_events = (trajectory_time(plan, tp) if started else -plan.times[0]) if events_on_trajectory else t
        # The IMU noise and the air velocity, drawn STEP_BLOCK steps at a time as sitl draws them (sitl.simulation).
        b = i % STEP_BLOCK
        if b == 0:
            imu_noise_rows(rng_imu, imu_scale, imu_block)
            gust_series(rng_wind, gust_a, gust_b, gust, wind_mean, wind_block)
        landed = vehicle_step_on_floor(plant, ep, dp, x, t_events, targets, vehicle_kind, imu_block[b], wind_block[b],
                                       dt, substeps, s, ground_z, landed, True)
        if landed and SETTLE <= cycle_out[PHASE] <= HOLD:
            counters[8] += 1

        if row_index >= 0:  # what the embedded controller asked of the rotors at t
            for k in range(4):
                log[row_index, 15 + k] = s.wrench[k]

        err = 0.0
        for k in range(3):
            err += (x[k] - r12[k]) ** 2
        if started and not (err < DIVERGENCE_M * DIVERGENCE_M):  # also catches NaN
            return i + 1, DIVERGED
    return n_steps, DONE


class LoopScratch(NamedTuple):
    """The loop's work arrays (its kernels allocate nothing: bridge.kernel), in the order _fly unpacks them."""

    est: np.ndarray         # (STATE_SIZE,) the estimate the cycle flies on
    r12: np.ndarray         # (12,) the reference
    cmd: np.ndarray         # (4,) the law's output
    targets: np.ndarray     # (4,) what the vehicle's autopilot flies
    meas: np.ndarray        # (4,) a delivered pose (x, y, z, yaw)
    zero3: np.ndarray       # (3,) no identification excitation
    values: np.ndarray      # (4,) what the cycle sent
    cycle_out: np.ndarray   # (CYCLE_OUT_SIZE,) int64, outer_loop.cycle_step's out
    # the outer loop's encoder: its yaw target, the wire fields of this cycle, what it asked (phi, theta, zdot)
    yaw_target: np.ndarray  # (1,)
    fields: np.ndarray      # (WIRE_SIZE,)
    asked: np.ndarray       # (3,)
    # the vehicle: sitl's guided translator, its decoded targets, its vertical controller (ArduCopter class),
    # a direct wrench
    gs: np.ndarray          # (GS_SIZE,)
    target: np.ndarray      # (TARGET_SIZE,)
    decoded: np.ndarray     # (TARGET_SIZE,)
    vs: np.ndarray          # the vertical controller's state
    wrench: np.ndarray      # (4,)
    capture: np.ndarray     # (2,) int64: the next mocap frame, frames dropped (capture_frames)
    pose_seq: np.ndarray    # (pose capacity,) int64
    imu_block: np.ndarray   # (STEP_BLOCK, IMU_NOISE_COLS) the IMU noise of this block of steps (sitl.sensors)
    wind_block: np.ndarray  # (STEP_BLOCK, 3) the air velocity in W of this block of steps (sitl.wind)


def new_loop_scratch(pose_capacity: int) -> LoopScratch:
    return LoopScratch(np.zeros(STATE_SIZE), np.zeros(12), np.zeros(4), np.zeros(4), np.zeros(4),
                       np.zeros(3), np.zeros(4), np.zeros(CYCLE_OUT_SIZE, dtype=np.int64), np.zeros(1),
                       np.zeros(WIRE_SIZE), np.zeros(3), np.zeros(GS_SIZE), np.zeros(TARGET_SIZE),
                       np.zeros(TARGET_SIZE), new_vertical_state(), np.zeros(4), np.zeros(2, dtype=np.int64),
                       np.zeros(pose_capacity, dtype=np.int64), np.zeros((STEP_BLOCK, IMU_NOISE_COLS)),
                       np.zeros((STEP_BLOCK, 3)))


# sitl's boot to the outer loop's plan start, as the lockstep pair runs: sitl's default --warmup (1 s) before
# it accepts arming, and the outer loop's parameter reads, start poses, the accelerometer's 2 s at rest
# (outer_loop.inertial_check's bias), mode change and arming retries around it (tools.flights.lockstep;
# tests/test_live_flight.py checks it). A real-time pair starts later by the outer loop's
# own start-up; live-experiment flies its batch twin from that flight's start (live_experiment.plan_zero_sim_s).
PREFLIGHT_S = 2.1012


@dataclass
class FlightSetup:
    """Everything a batch flight needs; a seed fixes every random draw.

    The flight is the live one's: the vehicle rests disarmed on the floor at `start_w` (sitl's --start)
    for `preflight_s`, then the outer loop's plan (outer_loop.flight_plan) takes it off to the
    trajectory's start, settles for `settle_s` (outer-loop's --settle), flies `duration_s` of the
    trajectory, holds its last point for `hold_s` and lands."""

    profile: VehicleProfile
    scenario: Scenario
    gains: str | dict                      # a gain file (name or path), or its table (outer_loop.laws.Law)
    reference: Reference
    seed: int = 0
    duration_s: float = 35.0
    control_rate_hz: float | None = None   # the outer loop's; None: the profile's (outer_loop.rate_hz)
    substeps: int = 1
    log_rate_hz: float = 100.0
    estimator: EstimatorParams = field(default_factory=load_estimator)
    impairment: Impairment | None = None   # link impairment on top of the scenario (bridge.impairment)
    stale_pose_s: float = STALE_POSE_S     # the outer loop's pose failsafes, as live (outer_loop.cycle)
    lost_pose_s: float = LOST_POSE_S
    settle_s: float = 4.0
    hold_s: float = HOLD_S
    start_w: tuple = (0.0, 0.0, 0.0, 0.0)
    preflight_s: float = PREFLIGHT_S
    takeoff_timeout_s: float = TAKEOFF_TIMEOUT_S


@dataclass
class FlightResult:
    setup: FlightSetup
    law_name: str
    gain_set: str
    status: int
    steps: int
    log: np.ndarray          # (rows, len(LOG_COLUMNS)), only rows actually flown
    counters: dict[str, int]
    law: Any                 # the law object, with its adapted memory

    @property
    def diverged(self) -> bool:
        return self.status == DIVERGED

    @property
    def pose_lost(self) -> bool:
        """The LAND failsafe took over before the end (the pose was older than lost_pose_s)."""
        return self.status == POSE_LOST

    @property
    def takeoff_failed(self) -> bool:
        """The vehicle never reached the trajectory's start (the take-off timed out and the plan landed it)."""
        return self.status == TAKEOFF_FAILED

    @property
    def touched_floor(self) -> bool:
        """The cycle's floor-contact failsafe landed it: it came down on the floor mid-flight."""
        return self.status == FLOOR_CONTACT_LANDED

    @property
    def failsafe_taken(self) -> bool:
        """Any failsafe: the pose's LAND or at least one cycle of its stale-pose level setpoint, the
        take-off's time-out, or the floor contact's LAND."""
        return self.pose_lost or self.takeoff_failed or self.touched_floor or self.counters["stale_pose_cycles"] > 0

    def column(self, name: str) -> np.ndarray:
        return self.log[:, COL[name]]


def _dividers(rate_hz: float, setup: FlightSetup) -> tuple[int, int]:
    control = setup.control_rate_hz or setup.profile.outer_rate_hz
    log = setup.log_rate_hz
    cdiv, ldiv = rate_hz / control, rate_hz / log
    if abs(cdiv - round(cdiv)) > 1e-9 or abs(ldiv - round(ldiv)) > 1e-9:
        raise ValueError(f"control ({control} Hz) and log ({log} Hz) rates must divide the "
                         f"vehicle rate ({rate_hz} Hz)")
    return int(round(cdiv)), int(round(ldiv))


def _as_read(value: float) -> float:
    """A REAL32 parameter as a client reads it off the wire (PARAM_VALUE carries float32)."""
    return float(np.float32(value))


def command_path(profile: VehicleProfile, ep) -> tuple:
    """The command path's figures, as each end of the live link has them: the outer loop's encoder from the
    vehicle's parameters as read over MAVLink (float32) and the profile (outer_loop.main), the vehicle's
    decoding, GUID_TIMEOUT, QB_YAW_TC and vertical controller from its own table (sitl.simulation)."""
    store = ParamStore(vehicle_params(profile, direct_enabled=True))
    lim = profile.values["limits"]
    cs = profile.values["command_scale"]
    up, down = _as_read(store["WPNAV_SPEED_UP"]) / 100.0, _as_read(store["WPNAV_SPEED_DN"]) / 100.0
    tilt = min(np.radians(store["ANGLE_MAX"] / 100.0), lim["tilt_max_rad"])
    enc_scale = scale_array(CommandScale(cs["pitch_max_rad"], cs["roll_max_rad"], cs["climb_max_m_s"],
                                         cs["yaw_rate_max_rad_s"]), ClimbScale(up, down), tilt)
    trp, ty = _as_read(store["QB_DIR_TRP_MAX"]), _as_read(store["QB_DIR_TY_MAX"])
    enc_direct = np.array([_as_read(store["QB_DIR_F_MAX"]), trp, trp, ty])
    veh_climb = climb_scale(store)
    veh_ds = direct_scale(store)
    vertical = vertical_controller_of(profile, ep)
    return (enc_scale, enc_direct, np.array([veh_climb.up_m_s, veh_climb.down_m_s]),
            np.array([veh_ds.thrust_max_n, *veh_ds.torque_max_nm]), float(store["QB_YAW_TC"]),
            float(store["GUID_TIMEOUT"]), 4.0 * ep.rotor_force_max_n,
            vertical.params if vertical is not None else NO_VERTICAL)


# A take-off reaches the trajectory's start well inside its time-out (the plan's, TAKEOFF_TIMEOUT_S): a flight's
# mocap and link draws and its log are sized for a take-off this long first, and it is flown again, sized for the
# whole time-out, only if it is still flying when they run out. Every stream draws its samples in order (the first
# n of a longer draw are the shorter draw; the mocap and link streams draw whole blocks; the loop draws the IMU's
# and the wind's as it goes), so the flight is the same to the bit either way.
LIKELY_TAKEOFF_S = 12.0


def fly(setup: FlightSetup) -> FlightResult:
    """Fly one batch flight and return its log."""
    likely = min(setup.takeoff_timeout_s, LIKELY_TAKEOFF_S)
    result = _fly_drawn(setup, likely)
    if result.steps == _length_of(setup, likely)[1] and likely < setup.takeoff_timeout_s:   # its draws ran out
        result = _fly_drawn(setup, setup.takeoff_timeout_s)
    return result


def _length_of(setup: FlightSetup, takeoff_s: float) -> tuple[float, int]:
    """A flight whose take-off lasts takeoff_s (rest, take-off, settle, trajectory, hold): seconds, steps."""
    flight_s = setup.preflight_s + takeoff_s + setup.settle_s + setup.duration_s + setup.hold_s
    return flight_s, int(round(flight_s * setup.profile.rate_hz)) + 1


def _fly_drawn(setup: FlightSetup, takeoff_s: float) -> FlightResult:
    """The flight, its random draws made for a take-off of takeoff_s (the plan's time-out stays the setup's)."""
    profile, scenario = setup.profile, setup.scenario
    rate = profile.rate_hz
    dt = 1.0 / rate
    control_div, log_div = _dividers(rate, setup)
    flight_s, n_steps = _length_of(setup, takeoff_s)
    # The live streams, spawned as sitl spawns them (sitl.simulation: wind, IMU, mocap) and the law's generator as
    # outer-loop seeds it. Each impaired link has its own stream (bridge.impairment.LinkDrawStream, numbered as
    # the live relays number it), so impairing a link reshuffles nothing.
    rng_wind, rng_imu, rng_mocap = (np.random.default_rng(s) for s in np.random.SeedSequence(setup.seed).spawn(3))
    rng_law = np.random.default_rng(setup.seed)

    plant = scenario.plant(profile)
    ep = profile.embedded()
    dp = scenario.disturbances(profile)
    law = Law(setup.gains, rng_law)
    # refused as sitl refuses to arm it (sitl.lift_limit): a vehicle that cannot hold what it carries
    heavy = vehicle_too_heavy(profile, scenario, direct=law.command_kind != NORMALIZED)
    if heavy is not None:
        raise FlightRefusedBeforeArming(f"{scenario.name} on {profile.name}: {heavy.long()}")
    wind = DrydenWind(scenario.wind, dt, rng_wind)   # its gusts' start drawn; the loop steps them
    mocap_period = 1.0 / scenario.mocap["rate_hz"]
    n_frames = int(flight_s / mocap_period) + 2
    mocap = draw_mocap_frames(scenario.mocap, rng_mocap, n_frames)
    duplicated = np.zeros(0, dtype=bool)
    n_control = (n_steps - 1) // control_div + 1
    cmd_delay, cmd_lost = np.zeros(n_control), np.zeros(n_control, dtype=np.bool_)
    if setup.impairment is not None and not setup.impairment.mocap.is_clean:
        mocap, duplicated = impair_mocap(mocap, LinkDrawStream(setup.impairment.mocap, setup.seed, "mocap"),
                                         mocap_period)
    if setup.impairment is not None and not setup.impairment.command.is_clean:
        # Numbered by control cycle; the live proxy numbers command frames by arrival (heartbeats among them).
        d = LinkDrawStream(setup.impairment.command, setup.seed, "command").first(n_control)
        keep = rate_capped(np.arange(n_control) * dt * control_div, setup.impairment.command.rate_cap_hz)
        cmd_delay, cmd_lost = d.added_latency_s, d.lost | ~keep
    if setup.impairment is not None and setup.impairment.loop_jitter_s > 0:
        # Loop-period jitter (bridge.realtime.DeadlineClock puts each wake off by |N(0, s)|): the outer
        # loop's cycle runs late, so its command reaches the vehicle that much later. The late
        # estimate it would have computed is the same prediction a little further on (second order).
        rng_jit = np.random.default_rng([setup.seed, LOOP_JITTER_STREAM])   # the live loops' stream
        cmd_delay = cmd_delay + np.abs(rng_jit.normal(0.0, setup.impairment.loop_jitter_s, n_control))

    start = np.asarray(setup.start_w, dtype=float)
    x = hover_state(start[0:3], start[3], plant)
    x[13:17] = 0.0          # resting on the floor, rotors stopped (sitl.vehicle.Vehicle(on_ground=True))
    plan = new_plan(setup.reference, setup.duration_s, setup.settle_s, setup.hold_s, setup.takeoff_timeout_s,
                    profile.values["outer_loop"]["liftoff_climb_ramp_m_s2"])
    est_mem = new_memory()
    log = np.full(((n_steps - 1) // log_div + 1, len(LOG_COLUMNS)), np.nan)
    counters = np.zeros(len(COUNTERS), dtype=np.int64)
    path = command_path(profile, ep)
    # Each link's delay line holds what is in flight at once: its longest latency's worth of samples.
    pose_cap = int(np.max(mocap.latency_s, initial=0.0) / mocap_period) + 8
    cmd_cap = int(np.max(cmd_delay, initial=0.0) / (dt * control_div)) + 8
    steps, status = _fly(*slots(law), law.command_kind,
                         plant, ep, dp, setup.estimator._replace(accel_max=accel_bound(profile.values)),
                         est_mem, setup.reference, plan, np.zeros(4), setup.preflight_s,
                         scenario.event_clock == "trajectory", *path,
                         x, n_steps, dt, setup.substeps, control_div, log_div, mocap_period,
                         rng_wind, wind.a, wind.b, wind.gust, wind.mean, rng_imu, imu_noise_scale(scenario.imu),
                         mocap.latency_s, mocap.dropped, mocap.noise, cmd_delay, cmd_lost,
                         setup.stale_pose_s, setup.lost_pose_s,
                         new_delay_line(pose_cap), np.zeros(pose_cap), np.zeros((pose_cap, POSE_SIZE)),
                         new_delay_line(cmd_cap), np.zeros(cmd_cap, dtype=np.int64), np.zeros((cmd_cap, WIRE_SIZE)),
                         new_scratch(), new_loop_scratch(pose_cap), log, counters)
    rows = (steps - 1) // log_div + 1
    if np.isnan(log[rows - 1, COL["t_sim"]]):   # ended inside the control step, before its row was written
        rows -= 1
    return FlightResult(setup, law.name, law.gain_set, status, steps, log[:rows],
                        dict(zip(COUNTERS, (int(c) for c in counters), strict=True))
                        | {"frames_duplicated": int(np.sum(duplicated[:counters[0]]))}, law)


def impair_mocap(mocap: MocapDraws, stream: LinkDrawStream, period_s: float):
    """The pose link's impairment applied to the scenario's mocap draws: more latency, more loss, a rate cap.
    Frame k takes the stream's sample k, as the live pose bridge gives it to the pose numbered k.

    A duplicate arrives after its original with the same capture time, so the
    estimator refuses it as not newer: it changes nothing flown and is only
    counted, as the live bridge's duplicates are: returned is which frames have a duplicate (the flight counts
    those it captured)."""
    n = len(mocap.latency_s)
    d = stream.first(n)
    keep = rate_capped(np.arange(n) * period_s, stream.link.rate_cap_hz)
    dropped = mocap.dropped | d.lost | ~keep
    return (MocapDraws(mocap.latency_s + d.added_latency_s, dropped, mocap.noise),
            d.duplicated & ~dropped)
