"""PX4's behaviour toward its clients (v1.14, multicopter), for a profile with autopilot = "px4".

Pure, as sitl.autopilot is: the process passes in the time and the vehicle's
state; out come what the vehicle flies and the STATUSTEXTs. What PX4 does
(its commander, failsafe framework and mavlink receiver at release/1.14) and
this copies:
- modes by PX4's numbers (main mode in custom_mode bits 16-23, AUTO's sub
  mode in 24-31: bridge.autopilot_dialect); it boots in POSCTL;
- every SET_ATTITUDE_TARGET with an attitude or with roll and pitch rates
  keeps the offboard signal alive, in any mode; its attitude setpoint is
  flown only in OFFBOARD (bridge.px4_attitude_target.decode_px4: the
  quaternion, the yaw rate as feed-forward, collective thrust on the motors'
  full scale, no climb loop);
- OFFBOARD is entered only while the signal is alive (a setpoint within
  COM_OF_LOSS_T), and so is arming in it: a client streams before it
  switches;
- in OFFBOARD with the signal lost for COM_OF_LOSS_T, the mode falls back to
  COM_OBL_RC_ACT's (Position, Altitude, Manual: hold the height, level;
  Land: AUTO.LAND; Hold: AUTO.LOITER; Terminate: motors off; Disarm) and
  back to OFFBOARD when setpoints come again (a mode fallback, cleared with
  its condition, as PX4's failsafe framework clears it);
- AUTO.LAND descends at MPC_LAND_SPEED; landed for COM_DISARM_LAND in any
  mode after flying, or armed for COM_DISARM_PRFLT without taking off:
  disarm; disarming in the air needs force (21196), as arming without the
  checks does.
Where sitl departs from PX4: a setpoint PX4 would fly but sitl cannot
(body rates, no thrust, a non-finite field) keeps the signal alive and is
flown as the hold (level, the height held), counted; Return has no home
to fly to here and lands where it is (a STATUSTEXT says so); the
ground-station link loss (NAV_DLL_ACT) is not acted on.
"""
from __future__ import annotations

import math

import numpy as np

from bridge.attitude_target import (DecodedTarget, TARGET_CLIMB_OR_THRUST, TARGET_EULER, TARGET_FLAGS,
                                    TARGET_HAS_ATTITUDE, TARGET_HAS_RATES, TARGET_HAS_THRUST, TARGET_RATES,
                                    TARGET_SIZE)
from bridge.autopilot_dialect import (PX4, PX4_AUTO_LOITER, PX4_MAIN_ALTCTL,
                                      PX4_MAIN_AUTO, PX4_MAIN_MANUAL, PX4_MAIN_POSCTL,
                                      PX4_MAIN_STABILIZED, px4_custom_mode)
from bridge.frames import body_rates_of_yaw_rate
from bridge.kernel import kernel
from bridge.px4_attitude_target import (PX4_ATTITUDE, PX4_EULER, PX4_NON_FINITE, PX4_QUATERNION_NORM, PX4_TARGET_SIZE,
                                        PX4_THRUST, PX4_YAW_RATE, decode_px4)
from sitl.autopilot import CRITICAL, INFO, NOTICE, WARNING, Autopilot
from sitl.params import FORCE_ARM_MAGIC
from sitl.px4_params import (OBL_ALTITUDE, OBL_DISARM, OBL_HOLD, OBL_LAND, OBL_MANUAL, OBL_POSITION, OBL_RETURN,
                             OBL_TERMINATE)
from sitl.vehicle import DIRECT

MANUAL, ALTCTL, POSCTL, STABILIZED = (px4_custom_mode(m) for m in (PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL,
                                                                    PX4_MAIN_STABILIZED))
OFFBOARD, AUTO_LAND = PX4.flown_mode, PX4.land_mode
AUTO_LOITER = px4_custom_mode(PX4_MAIN_AUTO, PX4_AUTO_LOITER)
# The modes sitl flies (no pilot: the manual ones hold level at the height they were entered at)
SELECTABLE = (MANUAL, ALTCTL, POSCTL, STABILIZED, OFFBOARD, AUTO_LOITER, AUTO_LAND)
FALLBACK = {OBL_POSITION: POSCTL, OBL_ALTITUDE: ALTCTL, OBL_MANUAL: STABILIZED, OBL_RETURN: AUTO_LAND,
            OBL_LAND: AUTO_LAND, OBL_HOLD: AUTO_LOITER}
TAKEN_OFF_M = 0.1   # the land detector's "in the air": this far above where it was armed


@kernel
def px4_guided_target(px4_target, target):
    """decode_px4's target as the guided translator's (TARGET_*): the attitude, the yaw feed-forward as the body
    rates of that Euler yaw rate, the collective thrust (a fraction of the rotors' full thrust)."""
    phi, theta = px4_target[PX4_EULER], px4_target[PX4_EULER + 1]
    for k in range(3):
        target[TARGET_EULER + k] = px4_target[PX4_EULER + k]
    flags = TARGET_HAS_ATTITUDE | TARGET_HAS_THRUST
    psidot = px4_target[PX4_YAW_RATE]
    if math.isnan(psidot):
        target[TARGET_RATES] = target[TARGET_RATES + 1] = target[TARGET_RATES + 2] = 0.0
    else:
        w = body_rates_of_yaw_rate(phi, theta, psidot)
        for k in range(3):
            target[TARGET_RATES + k] = w[k]
        flags |= TARGET_HAS_RATES
    target[TARGET_CLIMB_OR_THRUST] = px4_target[PX4_THRUST]
    target[TARGET_FLAGS] = flags


class Px4Autopilot(Autopilot):
    """Autopilot's interface (sitl.mavlink_server and sitl.simulation drive it the same way), PX4's rules."""

    dialect = PX4

    def __init__(self, params, translator, warmup_s: float = 1.0):
        super().__init__(params, translator, warmup_s)
        self.mode = self.user_mode = POSCTL   # what is flown (the heartbeat's), and what was asked for
        self.counters.update({"offboard_losses": 0, "setpoints_not_flown": 0, "setpoints_outside_offboard": 0})
        self._px4_target = np.zeros(PX4_TARGET_SIZE)
        self._target = np.zeros(TARGET_SIZE)
        self._armed_z = 0.0
        self._flew = False
        self._z = 0.0

    @property
    def mode_name(self) -> str:
        return PX4.mode_name(self.mode)

    @property
    def guided(self) -> bool:
        return self.mode == OFFBOARD

    def prearm_ok(self, t: float) -> bool:
        return t >= self.warmup_s

    def _signal_alive(self, t: float) -> bool:
        return self.last_setpoint_t is not None and t - self.last_setpoint_t <= self.params["COM_OF_LOSS_T"]

    # -- commands --------------------------------------------------------------------------------------
    def arm(self, t: float, force_code: float = 0.0) -> None:
        if self.armed:
            return
        if int(force_code) != FORCE_ARM_MAGIC:
            if self.mode == AUTO_LAND:
                self.refuse("Arming denied: not in an armable mode (AUTO.LAND)")
            if self.mode == OFFBOARD and not self._signal_alive(t):
                self.refuse("Arming denied: no offboard signal")
            if not self.prearm_ok(t):
                self.refuse("Preflight Fail: attitude estimate not yet settled")
            if self.lift_problem is not None:
                self.refuse(f"Preflight Fail: {self.lift_problem.short()}")
        self.armed = True
        self._armed_t = t
        self._armed_z = self._z
        self._flew = False
        self._say(INFO, "Armed by external command")

    def disarm(self, t: float, landed: bool, force_code: float = 0.0) -> None:
        if not self.armed:
            return
        if not landed and int(force_code) != FORCE_ARM_MAGIC:
            self.refuse("Disarming denied: not landed")
        self._disarm("Disarmed by external command")

    def set_mode(self, mode: int, t: float) -> None:
        if mode not in SELECTABLE:
            self.refuse(f"Switching to {PX4.mode_name(mode)} is currently not available")
        if mode == OFFBOARD and not self._signal_alive(t):
            self.refuse("Switching to Offboard is currently not available")
        self.user_mode = mode
        self._enter(mode)

    def _enter(self, mode: int) -> None:
        if mode == self.mode:
            return
        self.mode = mode
        self.translator.hold()   # nothing stale carries over; OFFBOARD flies the next setpoint
        self._say(INFO, f"Mode {self.mode_name}")

    # -- setpoints ---------------------------------------------------------------------------------------
    def wire_target(self, msg, t: float) -> str | None:
        """A SET_ATTITUDE_TARGET as PX4's receiver reads it: the signal kept alive, the attitude setpoint flown in
        OFFBOARD; None, or why it was not flown (the server counts it)."""
        fields = msg.fields()
        verdict = decode_px4(int(msg.type_mask), fields, self._px4_target)
        # PX4 counts any message with an attitude or with roll and pitch rates as the offboard signal
        self._fresh_setpoint(t)
        if verdict != PX4_ATTITUDE:
            self.counters["setpoints_not_flown"] += 1
            if self.mode == OFFBOARD:
                self.translator.hold()
            return {PX4_NON_FINITE: "attitude_target_nonfinite",
                    PX4_QUATERNION_NORM: "attitude_target_invalid"}.get(verdict, "attitude_target_not_flown")
        if self.mode != OFFBOARD:   # streamed before the switch: PX4 publishes no setpoint outside OFFBOARD
            self.counters["setpoints_outside_offboard"] += 1
            return None
        px4_guided_target(self._px4_target, self._target)
        self.translator.set(DecodedTarget.of_packed(self._target))
        self.counters["setpoints"] += 1
        return None

    def direct_target(self, wrench, t: float) -> None:
        self._refuse_quietly()   # PX4 1.14's receiver has no SET_ACTUATOR_CONTROL_TARGET

    def reject_target(self) -> None:
        if self.mode == OFFBOARD:
            self.translator.hold()

    def _fresh_setpoint(self, t: float) -> None:
        self.last_setpoint_t = t
        if self.timed_out:
            self.timed_out = False
            self._say(NOTICE, "Offboard signal regained")
            if self.user_mode == OFFBOARD and self.armed:
                self._enter(OFFBOARD)

    # -- the step ------------------------------------------------------------------------------------------
    def step(self, t: float, dt: float, yaw_now: float, z_now: float, zdot_now: float, landed: bool,
             out: np.ndarray) -> int:
        self._z = z_now
        self._check_offboard(t)
        if not self.armed:
            out[:] = 0.0
            self._landed_since = None
            return DIRECT
        if not landed and z_now > self._armed_z + TAKEN_OFF_M:
            self._flew = True
        if landed and self.mode != OFFBOARD and self.mode != AUTO_LAND:   # no pilot: idle on the ground
            out[:] = 0.0
            kind = DIRECT
        else:
            kind = self.translator.armed_step(self.mode == AUTO_LAND, self.params["MPC_LAND_SPEED"], None,
                                              t - self._armed_t, t, dt, yaw_now, z_now, zdot_now, landed,
                                              1.0 / self.params["MC_YAW_P"], out)
        self._land_detector(t, landed)
        return kind

    def _check_offboard(self, t: float) -> None:
        """The offboard signal lost while OFFBOARD is asked for: COM_OBL_RC_ACT's fallback."""
        if self.user_mode != OFFBOARD or self.timed_out or self.last_setpoint_t is None or self._signal_alive(t):
            return
        self.timed_out = True
        self.counters["offboard_losses"] += 1
        self.counters["timeouts"] += 1
        action = int(self.params["COM_OBL_RC_ACT"])
        if not self.armed:
            return
        if action == OBL_DISARM or action == OBL_TERMINATE:
            self._disarm("Failsafe: no offboard signal, " + ("disarming" if action == OBL_DISARM
                                                              else "flight termination"))
            return
        fallback = FALLBACK[action]
        self._say(CRITICAL, f"Failsafe: no offboard signal, activating {PX4.mode_name(fallback)}")
        if action == OBL_RETURN:
            self._say(WARNING, "Return: no home to fly to in sitl, landing here")
        self._enter(fallback)

    def _land_detector(self, t: float, landed: bool) -> None:
        if not landed:
            self._landed_since = None
            return
        if self._landed_since is None:
            self._landed_since = t
        delay = self.params["COM_DISARM_LAND"]
        if self._flew and delay > 0 and t - self._landed_since >= delay:
            self._disarm("Landing detected: disarming")
            return
        preflight = self.params["COM_DISARM_PRFLT"]
        if not self._flew and preflight > 0 and t - self._armed_t >= preflight:
            self._disarm("Disarmed: no take-off within COM_DISARM_PRFLT")

    def _disarm(self, why: str) -> None:
        super()._disarm(why)
        if self.mode == AUTO_LAND and self.user_mode != AUTO_LAND:   # a fallback's landing ends with the disarm
            self.mode = self.user_mode
