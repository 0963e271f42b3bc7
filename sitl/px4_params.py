"""A PX4 vehicle's parameters, as sitl serves them for a profile with autopilot = "px4".

PX4's names, units, defaults and ranges (its parameter definitions at
release/1.14: commander_params.c, mc_pos_control_params.c,
mc_att_control_params.c, ekf2_params.c, mavlink_params.c), for the ones a
companion computer flying OFFBOARD reads, watches or sets: the hover thrust
its collective thrust is normalized to, the tilt and climb limits, the
offboard-loss failsafe, the landing, the external-vision source. PX4's
integer parameters are INT32 and travel byte-wise in PARAM_VALUE's float
(bridge.autopilot_dialect); sitl.params.ParamStore holds their values.
"""
from __future__ import annotations

import math

from sitl.params import INT32, REAL32, ParamSpec

# COM_OBL_RC_ACT: what OFFBOARD falls back to when its setpoints stop (PX4's offboard_loss_failsafe_mode)
OBL_POSITION, OBL_ALTITUDE, OBL_MANUAL, OBL_RETURN, OBL_LAND, OBL_HOLD, OBL_TERMINATE, OBL_DISARM = range(8)


def px4_vehicle_params(profile, sysid: int = 1) -> list[ParamSpec]:
    """The parameter table of a PX4 vehicle built from its profile."""
    lim = profile.values["limits"]
    emb = profile.values["embedded"]
    return [
        ParamSpec("MAV_SYS_ID", sysid, INT32, 1, 250, "MAVLink system id (takes effect at restart)", True),
        ParamSpec("MAV_TYPE", 2, INT32, 2, 2, "2 = quadrotor", True),
        ParamSpec("CA_ROTOR_COUNT", 4, INT32, 4, 4, "rotors of the control allocation", True),
        # The hover thrust OFFBOARD's collective thrust is normalized to by the sender (PX4's default; the
        # vehicle's true hover thrust is its own: a run-book sets this from it)
        ParamSpec("MPC_THR_HOVER", 0.5, REAL32, 0.1, 0.8, "thrust at hover [0, 1]"),
        ParamSpec("MPC_TILTMAX_AIR", math.degrees(lim["tilt_max_rad"]), REAL32, 20.0, 89.0,
                  "maximum tilt in the air [deg]"),
        ParamSpec("MPC_Z_VEL_MAX_UP", lim["climb_up_max_m_s"], REAL32, 0.5, 8.0, "maximum climb rate [m/s]"),
        ParamSpec("MPC_Z_VEL_MAX_DN", lim["climb_down_max_m_s"], REAL32, 0.5, 4.0, "maximum descent rate [m/s]"),
        ParamSpec("MPC_LAND_SPEED", 0.7, REAL32, 0.6, 4.0, "AUTO.LAND's descent rate [m/s]"),
        ParamSpec("MC_YAW_P", 1.0 / emb["tau_yaw_rate_s"], REAL32, 0.1, 5.0, "yaw angle gain [1/s]"),
        ParamSpec("COM_OF_LOSS_T", emb["guid_timeout_s"], REAL32, 0.0, 60.0,
                  "no offboard setpoint this long [s]: the offboard signal is lost"),
        ParamSpec("COM_OBL_RC_ACT", OBL_POSITION, INT32, 0, 7,
                  "offboard loss: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
        ParamSpec("COM_DISARM_LAND", 2.0, REAL32, -1.0, 20.0, "disarm this long after landing [s]; -1: never"),
        ParamSpec("COM_DISARM_PRFLT", 10.0, REAL32, -1.0, 20.0,
                  "disarm this long after arming without a take-off [s]; -1: never"),
        ParamSpec("NAV_DLL_ACT", 0, INT32, 0, 6, "ground-station link loss: 0 none, 1 Hold, 2 Return, 3 Land, "
                  "5 Terminate, 6 Disarm (sitl serves it, and does not act on it)"),
        ParamSpec("COM_ARM_WO_GPS", 1, INT32, 0, 1, "1 = arming allowed without GPS"),
        # External vision as PX4's EKF2 takes it (VISION_POSITION_ESTIMATE, ODOMETRY); sitl flies on its own state
        # whatever they say, and counts the poses it is sent
        ParamSpec("EKF2_EV_CTRL", 15, INT32, 0, 15, "external vision: 1 horizontal, 2 vertical, 4 velocity, 8 yaw"),
        ParamSpec("EKF2_HGT_REF", 1, INT32, 0, 3, "height reference: 0 baro, 1 GPS, 2 range, 3 vision"),
        ParamSpec("EKF2_GPS_CTRL", 7, INT32, 0, 15, "GPS aiding: 0 none"),
        ParamSpec("EKF2_MAG_TYPE", 0, INT32, 0, 6, "magnetometer fusion: 0 automatic, 5 none"),
        ParamSpec("EKF2_EV_DELAY", 0.0, REAL32, 0.0, 300.0, "external vision's delay [ms]"),
        ParamSpec("SDLOG_MODE", 0, INT32, -1, 4, "flight log: 0 from arming to disarming"),
    ]
