"""The outer loop's cycle, once: the estimate in; the plan, the reference, the law, the decision and the
command on the wire out.

`cycle_step` is compiled and pure (no clock, no I/O): the `outer-loop` process
(outer_loop.main) calls it every cycle on its own parts and sends what it
wrote; the batch flight (tools.flights.batch_flight) calls it inside its
compiled loop and hands the fields to its command link. So both fly one
cycle, not two kept in step:

1. from the plan's zero (t >= 0): the take-off reference follows the vehicle
   (plan_advance, when the pose is usable), the plan's phase, the reference
   (outer_loop.flight_plan, outer_loop.references);
2. the law steps (outer_loop.laws.dispatch) in take-off to hold, with a
   usable pose, not while landing, and not while the vehicle is still on the
   ground in a take-off (a plain climb request is sent then);
3. outer_loop.cycle.decide: the phase, the failsafe, the action;
4. the command: LEVEL is the level, zero-climb setpoint; LAW is the lift-off
   climb, the law's normalized command (bridge.command_encoding, with the
   lean clamped, the encoder's own yaw target, and for PX4 the climb loop
   closed on the estimate's zdot) or its direct thrust and
   torques (bridge.actuator_target); a command that is not finite is never
   encoded: the level setpoint goes instead (flag INVALID_ENCODING).
What the caller does with a LAND, a STOP or a DONE (the commander's land,
the exit) is not the cycle's: out[ACTION] says which.
"""
from __future__ import annotations

import math

from bridge.actuator_target import encode_controls
from bridge.command_encoding import SCALE_UP, encode_level_climb, encode_normalized
from bridge.kernel import kernel
from outer_loop.cycle import FLOOR_CONTACT, HOLD, LAW, LEVEL, TAKEOFF, WAIT, decide, pose_usable
from outer_loop.flight_plan import liftoff_climb, plan_advance, plan_floor_contact, plan_on_ground, plan_phase, \
    plan_reference, trajectory_time
from outer_loop.laws.common import DIRECT, NORMALIZED
from outer_loop.laws.dispatch import law_step
from outer_loop.references import reference_at

# What the cycle sent (the flight log's `kind`): nothing, the level failsafe, the lift-off climb, or the law's
# command as its kind (outer_loop.laws.common: NORMALIZED, DIRECT).
SENT_NOTHING, SENT_LEVEL, SENT_CLIMB = -1, -2, -3
# out[]: the cycle's phase, failsafe and action (outer_loop.cycle), what it sent, and its flags.
PHASE, FAILSAFE, ACTION, SENT, FLAGS, OUT_SIZE = range(6)
LAW_STEPPED, LAW_INVALID, INVALID_ENCODING = 1, 2, 4


# inline="always" (numba's typed-IR inlining, bridge.kernel): the batch loop calls this every control step, and a
# call would pass every law's gains and memory (tuples of records holding arrays) field by field.
@kernel(inline="always")
def cycle_step(law_id, law_gains, law_mem, command_kind, plan, ref, t, dt_law, dt_encode, state, age_s,
               stale_s, lost_s, telemetry_gap, armed, landing_cause, taken_over, alarm, stop, shadow,
               enc_scale, enc_direct, yaw_target, extra, r12, cmd, values, fields, asked, out):
    """One cycle at plan time t [s] on the estimate `state` (STATE_SIZE; its pose age_s [s]).

    The law: law_id, law_gains, law_mem as outer_loop.laws.dispatch.slots gives them, command_kind its
    kind; plan and ref the flight plan's PlanData and the trajectory. dt_law is the time since the last
    cycle (the law's step), dt_encode the period the encoder's yaw target advances by. The facts decide
    takes beside (telemetry_gap ... shadow) are the process's. enc_scale is bridge.command_encoding's scale
    array, enc_direct the vehicle's (thrust [N], roll, pitch, yaw torque [N m]) full scale, yaw_target (1,)
    the encoder's yaw target (advanced here), extra (3,) an identification's excitation (zero otherwise).

    Written: r12 the reference (12,), cmd the law's output (4,), values what the log records as sent (4,),
    fields the wire fields (SET_ATTITUDE_TARGET's 8, or the 8 actuator controls for DIRECT), asked the
    (phi, theta, zdot) asked of the vehicle, out[OUT_SIZE] (PHASE ... FLAGS)."""
    plan_ph = WAIT
    usable = pose_usable(age_s, lost_s)
    if t >= 0.0:
        if usable:
            plan_advance(plan, t, state[0:3], state[4:7])   # the take-off waits for the vehicle to follow
        plan_ph = plan_phase(plan, t)
        if plan_reference(plan, plan_ph, r12):
            reference_at(ref, trajectory_time(plan, t), r12)
    lifting = plan_ph == TAKEOFF and plan_on_ground(plan) and command_kind == NORMALIZED
    flags = 0
    ok = True
    if landing_cause < 0 and TAKEOFF <= plan_ph <= HOLD and usable and not lifting:
        ok = law_step(law_id, law_gains, law_mem, state, r12, dt_law, cmd)
        flags |= LAW_STEPPED
        if not ok:
            flags |= LAW_INVALID
    if plan_floor_contact(plan, t, plan_ph, usable, state[2], r12[2]) and alarm <= 0:
        alarm = FLOOR_CONTACT
    phase, failsafe, action = decide(plan_ph, age_s, stale_s, lost_s, ok, telemetry_gap,
                                     command_kind != NORMALIZED, armed, landing_cause, taken_over, alarm,
                                     stop, shadow)
    sent = SENT_NOTHING
    for k in range(4):
        values[k] = 0.0
    if action == LAW and lifting:   # on the ground: a plain climb request, the law not stepped
        climb = liftoff_climb(plan, t, enc_scale[SCALE_UP])
        encode_level_climb(enc_scale, climb, state[6], yaw_target, fields, asked)
        values[2] = climb
        sent = SENT_CLIMB
    elif action == LAW and command_kind == NORMALIZED:
        if encode_normalized(enc_scale, cmd, extra, dt_encode, state[6], yaw_target, fields, asked):
            for k in range(4):
                values[k] = cmd[k]
            sent = NORMALIZED
        else:
            flags |= INVALID_ENCODING
    elif action == LAW:
        finite = True
        for k in range(4):
            finite = finite and math.isfinite(cmd[k])
        if finite:
            encode_controls(cmd[0], cmd[1], cmd[2], cmd[3], enc_direct[0], enc_direct[1:4], fields)
            for k in range(4, fields.shape[0]):
                fields[k] = 0.0
            for k in range(4):
                values[k] = cmd[k]
            sent = DIRECT
        else:
            flags |= INVALID_ENCODING
    if action == LEVEL or flags & INVALID_ENCODING:   # any law: level, through the vehicle's own attitude loop
        encode_level_climb(enc_scale, 0.0, state[6], yaw_target, fields, asked)
        sent = SENT_LEVEL
    out[PHASE], out[FAILSAFE], out[ACTION], out[SENT], out[FLAGS] = phase, failsafe, action, sent, flags
