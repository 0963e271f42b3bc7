"""ArduCopter's behaviour toward its clients: modes, arming, guided setpoints, timeouts, landing.

Pure: the process passes in the time and the vehicle's state; out come what
the vehicle flies this step, and the events a ground station should hear
(STATUSTEXT). What ArduCopter does and we copy:
- custom modes by ArduCopter's numbers; SET_ATTITUDE_TARGET read only in
  GUIDED and GUIDED_NOGPS; LAND descends at LAND_SPEED, level, and disarms
  about a second after touchdown;
- arming refused until the pre-arm checks pass (here: the boot warm-up, the
  attitude estimate of a real autopilot settling), and in LAND; forced
  arming (param2 21196) skips the checks; disarming in flight needs force;
- armed on the ground with no climb asked for DISARM_DELAY seconds: disarm;
- no setpoint for GUID_TIMEOUT seconds in a guided mode: level, hold the
  altitude (sitl.guided_target), a STATUSTEXT, no mode change; the next
  setpoint takes over again;
- STABILIZE has no pilot here: its sticks read centred, throttle down on the
  ground (it stays there) and at hover in the air (level, zero climb).
Direct thrust/torque targets (SET_ACTUATOR_CONTROL_TARGET) are accepted in the
guided modes when QB_DIRECT_ENABLE is 1, with the same timeout.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bridge import attitude_target
from bridge.attitude_target import DecodedTarget
from bridge.autopilot_dialect import (ARDUCOPTER_GUIDED, ARDUCOPTER_GUIDED_NOGPS, ARDUCOPTER_LAND, ARDUCOPTER_STABILIZE,
                                      ARDUPILOT)
from sitl.guided_target import GuidedTranslator, TargetOutOfRange, check_ranges, setpoint_timed_out
from sitl.params import FORCE_ARM_MAGIC, GUID_OPTIONS_THRUST_AS_THRUST, ParamStore, climb_scale
from sitl.vehicle import DIRECT, TARGETS

# ArduCopter's modes, the ones sitl answers to (bridge.autopilot_dialect holds their numbers and names)
STABILIZE, GUIDED, LAND, GUIDED_NOGPS = ARDUCOPTER_STABILIZE, ARDUCOPTER_GUIDED, ARDUCOPTER_LAND, ARDUCOPTER_GUIDED_NOGPS
MODE_NAMES = ARDUPILOT.mode_names
GUIDED_MODES = (GUIDED, GUIDED_NOGPS)
ARMABLE_MODES = (STABILIZE, GUIDED, GUIDED_NOGPS)
LAND_DISARM_DELAY_S = 1.0  # ArduCopter's landing detector needs ~1 s on the ground

# Severities of STATUSTEXT (MAV_SEVERITY_*)
CRITICAL, WARNING, NOTICE, INFO = 2, 4, 5, 6


@dataclass(frozen=True)
class Event:
    severity: int
    text: str


class CommandRefused(Exception):
    """The command is understood but not carried out now; str() says why (sent as STATUSTEXT)."""


class Autopilot:
    dialect = ARDUPILOT

    def __init__(self, params: ParamStore, translator: GuidedTranslator, warmup_s: float = 1.0):
        self.params = params
        self.translator = translator
        self.warmup_s = warmup_s
        self.mode = STABILIZE
        self.armed = False
        self.events: list[Event] = []
        self.last_setpoint_t: float | None = None
        self.timed_out = False
        self.direct: np.ndarray | None = None   # (F, tau_x, tau_y, tau_z) when flying direct
        self.lift_problem = None                 # sitl.lift_limit.TooHeavy: arming is refused
        self._landed_since: float | None = None
        self._idle_since: float | None = None    # armed, landed, no climb asked
        self._armed_t = 0.0
        self.counters = {"setpoints": 0, "direct_setpoints": 0, "timeouts": 0, "refused_commands": 0}

    # -- state clients read -------------------------------------------------
    def prearm_ok(self, t: float) -> bool:
        return t >= self.warmup_s or self.params["ARMING_CHECK"] == 0

    @property
    def mode_name(self) -> str:
        return MODE_NAMES[self.mode]

    @property
    def guided(self) -> bool:
        """In a mode that flies a companion computer's setpoints (the heartbeat's GUIDED flag)."""
        return self.mode in GUIDED_MODES

    def _say(self, severity: int, text: str) -> None:
        self.events.append(Event(severity, text))

    def refuse(self, text: str) -> None:
        self.counters["refused_commands"] += 1
        self._say(CRITICAL, text)
        raise CommandRefused(text)

    # -- commands (raise CommandRefused to answer MAV_RESULT_FAILED) -----------
    def arm(self, t: float, force_code: float = 0.0) -> None:
        if self.armed:
            return
        forced = int(force_code) == FORCE_ARM_MAGIC
        if not forced:
            if self.mode not in ARMABLE_MODES:
                self.refuse(f"Arm: Mode not armable ({self.mode_name})")
            if not self.prearm_ok(t):
                self.refuse("PreArm: waiting for the attitude estimate to settle")
            if self.lift_problem is not None:
                self.refuse(f"PreArm: {self.lift_problem.short()}")
        self.armed = True
        self._idle_since = t
        self._armed_t = t
        if self.translator.vertical is not None:
            self.translator.vertical.arm()
        self._say(INFO, "Arming motors")

    def disarm(self, t: float, landed: bool, force_code: float = 0.0) -> None:
        if not self.armed:
            return
        if not landed and int(force_code) != FORCE_ARM_MAGIC:
            self.refuse("Disarm: vehicle is flying (force to disarm in the air)")
        self._disarm("Disarming motors")

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.direct = None
        self.translator.hold()
        self.last_setpoint_t = None
        self.timed_out = False
        self._say(INFO, why)

    def set_mode(self, mode: int, t: float) -> None:
        if mode not in MODE_NAMES:
            self.refuse(f"Mode change to {mode} failed: unknown mode")
        if mode == self.mode:
            return
        self.mode = mode
        # Entering a mode starts from "hold": no stale target carries over.
        self.translator.hold()
        self.direct = None
        self.last_setpoint_t = None
        self.timed_out = False
        self._say(INFO, f"Mode {self.mode_name}")

    # -- setpoints ----------------------------------------------------------------
    def wire_target(self, msg: attitude_target.AttitudeTarget, t: float) -> str | None:
        """A SET_ATTITUDE_TARGET as ArduCopter reads it (bridge.attitude_target, its climb scale and GUID_OPTIONS):
        flown, None; or refused (levelled and held), the reason the server counts."""
        thrust_is_thrust = bool(int(self.params["GUID_OPTIONS"]) & GUID_OPTIONS_THRUST_AS_THRUST)
        try:
            target = attitude_target.decode(msg, climb_scale(self.params), thrust_is_thrust)
            check_ranges(target)
        except attitude_target.RejectedTarget as e:
            self.reject_target()
            return "attitude_target_nonfinite" if "non-finite" in str(e) else "attitude_target_invalid"
        except TargetOutOfRange:
            self.reject_target()
            return "attitude_target_out_of_range"
        self.attitude_target(target, t)
        return None

    def attitude_target(self, target: DecodedTarget, t: float) -> None:
        if self.mode not in GUIDED_MODES:
            self._refuse_quietly()
            return
        self.translator.set(target)
        self.direct = None
        self._fresh_setpoint(t)
        self.counters["setpoints"] += 1

    def direct_target(self, wrench: np.ndarray, t: float) -> None:
        if self.mode not in GUIDED_MODES or self.params["QB_DIRECT_ENABLE"] != 1:
            self._refuse_quietly()
            return
        self.direct = np.array(wrench, dtype=float)
        self._fresh_setpoint(t)
        self.counters["direct_setpoints"] += 1

    def reject_target(self) -> None:
        """A setpoint that failed decoding: ArduCopter levels and holds altitude."""
        if self.mode in GUIDED_MODES:
            self.translator.hold()
            self.direct = None

    def _refuse_quietly(self) -> None:
        # Setpoints outside a guided mode are ignored, as ArduCopter does, without a STATUSTEXT flood.
        self.counters["refused_commands"] += 1

    def _fresh_setpoint(self, t: float) -> None:
        self.last_setpoint_t = t
        if self.timed_out:
            self.timed_out = False
            self._say(NOTICE, "Guided: setpoints resumed")

    # -- the step -------------------------------------------------------------------
    def step(self, t: float, dt: float, yaw_now: float, z_now: float, zdot_now: float, landed: bool,
             out: np.ndarray) -> int:
        """This step's vehicle input into out[4]; returns the vehicle_step kind."""
        self._check_timeout(t)
        if not self.armed:
            out[:] = 0.0
            self._landed_since = None
            return DIRECT
        if self.mode in GUIDED_MODES or self.mode == LAND:   # the one armed step (sitl.guided_target.armed_step)
            kind = self.translator.armed_step(self.mode == LAND, self.params["LAND_SPEED"] / 100.0, self.direct,
                                              t - self._armed_t, t, dt, yaw_now, z_now, zdot_now, landed,
                                              self.params["QB_YAW_TC"], out)
        else:  # STABILIZE, no pilot: throttle down on the ground, hover in the air
            if landed:
                out[:] = 0.0
                kind = DIRECT
            else:
                out[:] = 0.0
                kind = TARGETS
        self._landing_checks(t, landed, kind, out)
        return kind

    def _check_timeout(self, t: float) -> None:
        if self.mode not in GUIDED_MODES or self.last_setpoint_t is None or self.timed_out:
            return
        if setpoint_timed_out(t, self.last_setpoint_t, self.params["GUID_TIMEOUT"]):
            self.timed_out = True
            self.translator.hold()
            self.direct = None
            self.counters["timeouts"] += 1
            self._say(WARNING, f"Guided: no setpoint for {self.params['GUID_TIMEOUT']:g} s, levelling")

    def _landing_checks(self, t: float, landed: bool, kind: int, out: np.ndarray) -> None:
        if not landed:
            self._landed_since = None
            self._idle_since = None
            return
        if self._landed_since is None:
            self._landed_since = t
        if self.mode == LAND and t - self._landed_since >= LAND_DISARM_DELAY_S:
            self._disarm("Land complete: disarming")
            return
        # A climb rate above zero, or (flying thrust directly) any thrust at all.
        asks_climb = out[0] > 0.0 if kind == DIRECT else out[2] > 0.0
        if asks_climb:
            self._idle_since = None
            return
        if self._idle_since is None:
            self._idle_since = t
        delay = self.params["DISARM_DELAY"]
        if delay > 0 and t - self._idle_since >= delay:
            self._disarm(f"Auto disarm: landed {delay:g} s without a climb")

    @property
    def system_status(self) -> str:
        if not self.armed:
            return "STANDBY"
        return "CRITICAL" if self.timed_out else "ACTIVE"
