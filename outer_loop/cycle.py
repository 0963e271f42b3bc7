"""The outer loop's decision each cycle: what phase it is in, which failsafe holds, what goes to the vehicle.

One pure function (`decide`, compiled; no clock: the pose age and every other
fact come in as arguments), used by the `outer-loop` process
(outer_loop/main.py) and by the batch loop (tools/flights/batch_flight.py), so a
batch flight flies the live failsafe policy by construction.

Facts, highest priority first, and what each makes of the cycle:

| fact                                                     | failsafe        | action      | exit |
|----------------------------------------------------------|-----------------|-------------|------|
| someone else took the vehicle out of our mode            | mode_changed    | STOP        | 5    |
| the vehicle disarmed while we were not landing it        | disarmed        | STOP        | 6    |
| landing (ours) and the vehicle has disarmed              | (what started it)| DONE       | 0, 7 |
| landing (ours) still armed                               | (what started it)| LAND       |      |
| SIGINT/SIGTERM                                           | signal          | LAND        |      |
| pose age not finite, negative, or above lost_s           | pose_lost       | LAND        |      |
| a watch's alarm (the process's or the cycle's own):      |                 |             |      |
|   a parameter the encoding or a failsafe depends on      | param_changed   | LAND        | 7    |
|   the autopilot flies a target we did not send           | foreign_command | LAND        | 9    |
|   on the floor after the take-off (FLOOR_CONTACT_S)      | floor_contact   | LAND        | 10   |
| the plan says land                                       | planned_land    | LAND        |      |
| before the plan's zero                                   | -               | NOTHING     |      |
| pose age above stale_s                                   | stale_pose      | LEVEL       |      |
| the law's output is not finite                           | invalid_command | LEVEL       |      |
| telemetry gap, a direct-torque law (it needs ATTITUDE)   | telemetry_gap   | LEVEL       |      |
| telemetry gap, a normalized law (poses suffice)          | telemetry_gap   | LAW         |      |
| otherwise                                                | none            | LAW         |      |

LEVEL is zero tilt, zero climb, zero yaw rate through the vehicle's own
attitude loop, whatever the law's kind. A shadow run ends where a real one
would land (its LAND becomes STOP with exit 0: landing is not ours to fly),
and it neither watches the mode nor the arming (it commands nothing). Which
failsafe caused a LAND is the one the cycle that started it reports.
"""
from __future__ import annotations

import math

from bridge.kernel import kernel

# The pose failsafes' defaults (the process's --stale-pose-s, --lost-pose-s; the batch loop's FlightSetup).
STALE_POSE_S = 0.2   # six 30 Hz frames, or 190 ms of added latency at 30 Hz
LOST_POSE_S = 1.0

# Phases, as the flight log numbers them (outer_loop.flight_log.PHASES).
WAIT, TAKEOFF, SETTLE, TRACK, HOLD, LAND, DONE_PHASE = range(7)
# Failsafes, as the flight log numbers them (outer_loop.flight_log.FAILSAFES: append only).
(NONE, STALE_POSE, POSE_LOST, INVALID_COMMAND, SIGNAL, TELEMETRY_GAP, MODE_CHANGED, DISARMED,
 PARAM_CHANGED, PLANNED_LAND, FOREIGN_COMMAND, FLOOR_CONTACT) = range(12)
NO_ALARM = -1   # decide's alarm when no watch has raised one
# Actions.
NOTHING, LAW, LEVEL, LAND_NOW, STOP, DONE = range(6)
# Exit codes of the process (documented in outer_loop/main.py and the README).
EXIT_FLOWN, EXIT_REFUSED, EXIT_VEHICLE_LOST, EXIT_NO_POSES, EXIT_MODE_TAKEN, EXIT_DISARMED, \
    EXIT_PARAM_CHANGED, EXIT_FAILED_AFTER_ARMING, EXIT_FOREIGN_COMMAND, EXIT_FLOOR_CONTACT = 0, 2, 3, 4, 5, 6, 7, 8, 9, 10
# The alarms' exit codes, once their landing is done.
_EXIT_OF_ALARM = {PARAM_CHANGED: EXIT_PARAM_CHANGED, FOREIGN_COMMAND: EXIT_FOREIGN_COMMAND,
                  FLOOR_CONTACT: EXIT_FLOOR_CONTACT}


@kernel
def pose_usable(age_s: float, lost_s: float) -> bool:
    """A pose age the loop may fly on: finite, not negative, not past the lost bound."""
    return math.isfinite(age_s) and 0.0 <= age_s <= lost_s


@kernel
def decide(plan_phase: int, pose_age_s: float, stale_s: float, lost_s: float, command_valid: bool,
           telemetry_gap: bool, direct: bool, armed: bool, landing_cause: int, taken_over: bool,
           alarm: int, stop_signal: bool, shadow: bool):
    """(phase, failsafe, action) for one cycle; see the module's table.

    landing_cause is the failsafe of the cycle that started our landing (-1: not landing): a landing,
    once started, is carried through whatever the other facts do. alarm is a failsafe a watch raised
    (PARAM_CHANGED, FOREIGN_COMMAND, FLOOR_CONTACT) or NO_ALARM: each lands."""
    if not shadow:
        if taken_over:
            return plan_phase, MODE_CHANGED, STOP
        if not armed:
            if landing_cause >= 0:
                return DONE_PHASE, landing_cause, DONE
            return plan_phase, DISARMED, STOP
    if landing_cause >= 0:
        return LAND, landing_cause, LAND_NOW
    land_because = -1
    if stop_signal:
        land_because = SIGNAL
    elif not pose_usable(pose_age_s, lost_s):
        land_because = POSE_LOST
    elif alarm > NONE:   # (NO_ALARM, and NONE itself, raise nothing)
        land_because = alarm
    elif plan_phase == LAND:
        land_because = PLANNED_LAND
    if land_because >= 0:
        return LAND, land_because, STOP if shadow else LAND_NOW
    if plan_phase == WAIT:
        return WAIT, NONE, NOTHING
    if pose_age_s > stale_s:
        return plan_phase, STALE_POSE, LEVEL
    if not command_valid:
        return plan_phase, INVALID_COMMAND, LEVEL
    if telemetry_gap and not shadow:   # a shadow run asks for no telemetry: silence is expected
        return plan_phase, TELEMETRY_GAP, LEVEL if direct else LAW
    return plan_phase, NONE, LAW


def exit_code(action: int, failsafe: int) -> int:
    """The process's exit code when a cycle ends the flight (STOP or DONE) with this failsafe."""
    if action == DONE:
        return _EXIT_OF_ALARM.get(failsafe, EXIT_FLOWN)
    return {MODE_CHANGED: EXIT_MODE_TAKEN, DISARMED: EXIT_DISARMED}.get(failsafe, EXIT_FLOWN)
