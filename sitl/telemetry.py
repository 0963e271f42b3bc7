"""The messages a client reads from the vehicle, built from its state (NED/FRD on the wire).

The simulation is in W/FLU (bridge.frames); every conversion to MAVLink's
NED/FRD happens here, through bridge.frames. W is north-west-up: NED north
is W x, east is -W y. GLOBAL_POSITION_INT and HOME_POSITION place the lab at a
configured geodetic origin (the home position).

`STREAMABLE` lists what SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM can turn
on; `STREAM_GROUPS` is ArduPilot's grouping of them for REQUEST_DATA_STREAM
(the legacy request MAVProxy still sends).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import frames
from bridge.clock import SYSTEM
from bridge.attitude_target import climb_rate_to_thrust
from bridge.autopilot_dialect import PX4
from bridge.imu import scaled_gyro_fields, scaled_imu_fields
from sitl.vehicle import ATTITUDE_THRUST

_ENC = mavlink.MAVLink(None)  # message constructors only; packing is per peer

ID = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in (
    "HEARTBEAT", "SYS_STATUS", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT", "HOME_POSITION", "GPS_GLOBAL_ORIGIN", "EXTENDED_SYS_STATE",
    "ATTITUDE_TARGET", "VFR_HUD", "SYSTEM_TIME", "AUTOPILOT_VERSION", "SCALED_IMU")}

STREAMABLE = {ID[n] for n in ("HEARTBEAT", "SYS_STATUS", "ATTITUDE", "ATTITUDE_QUATERNION",
                              "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "HOME_POSITION",
                              "EXTENDED_SYS_STATE", "ATTITUDE_TARGET", "VFR_HUD", "SYSTEM_TIME",
                              "SCALED_IMU")}   # SCALED_IMU by SET_MESSAGE_INTERVAL only, as ArduPilot
REQUESTABLE = STREAMABLE | {ID["AUTOPILOT_VERSION"], ID["GPS_GLOBAL_ORIGIN"]}

STREAM_GROUPS = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (ID["SYS_STATUS"], ID["EXTENDED_SYS_STATE"]),
    mavlink.MAV_DATA_STREAM_POSITION: (ID["GLOBAL_POSITION_INT"], ID["LOCAL_POSITION_NED"]),
    mavlink.MAV_DATA_STREAM_EXTRA1: (ID["ATTITUDE"],),
    mavlink.MAV_DATA_STREAM_EXTRA2: (ID["VFR_HUD"],),
    mavlink.MAV_DATA_STREAM_EXTRA3: (ID["SYSTEM_TIME"],),
}

S = mavlink  # sensor bits below
_SENSORS = (S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | S.MAV_SYS_STATUS_SENSOR_3D_MAG | S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
            | S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | S.MAV_SYS_STATUS_AHRS
            | S.MAV_SYS_STATUS_SENSOR_BATTERY)
_PREARM = S.MAV_SYS_STATUS_PREARM_CHECK
# No fence, told as ArduPilot tells it: GEOFENCE is neither present nor enabled, but healthy, since its SYS_STATUS
# sets the health bit whenever the fence has not failed and an absent fence never has (GCS_MAVLINK,
# AC_Fence::sys_status_failed). A ground station that reads the health bit alone (MAVProxy's fence module)
# announced "fence breach" on connect while the bit was clear.
_FENCE_HEALTHY = S.MAV_SYS_STATUS_GEOFENCE
_CAPABILITIES = (S.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | S.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                 | S.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | S.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | S.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                 | S.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)  # values are cast to float, as ArduPilot
# PX4 sends its integer parameters' bytes in the float and says so
_PX4_CAPABILITIES = (_CAPABILITIES & ~S.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                     | S.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | 255  # reads as ArduCopter 4.5.0 (official)
PX4_FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # reads as PX4 v1.14.0 (official)
_SYSTEM_STATUS = {"STANDBY": S.MAV_STATE_STANDBY, "ACTIVE": S.MAV_STATE_ACTIVE, "CRITICAL": S.MAV_STATE_CRITICAL}
BATTERY_MV = 12000  # no battery model: a constant, healthy 3S pack


@dataclass(frozen=True)
class Origin:
    lat_deg: float
    lon_deg: float
    alt_m: float


def _deg_e7(v: float) -> int:
    return int(round(v * 1e7))


class Telemetry:
    """Builds messages from the simulation (sitl.simulation.Simulation) on request."""

    def __init__(self, sim, origin: Origin, uid: int, clock=SYSTEM):
        self.sim = sim
        self.origin = origin
        self.uid = uid
        self.clock = clock     # SYSTEM_TIME's wall time (bridge.clock)

    # A few derived quantities, shared by several messages.
    def _boot_ms(self) -> int:
        return int(self.sim.t * 1000.0) & 0xFFFFFFFF

    def _ned(self):
        x = self.sim.vehicle.x
        return frames.world_to_ned(x[0:3]), frames.world_to_ned(x[3:6])

    def _attitude_ned(self):
        eta = self.sim.eta
        roll, pitch, yaw = frames.euler_world_to_ned(eta[0], eta[1], eta[2])
        rates = frames.flu_to_frd(self.sim.vehicle.x[10:13])
        return roll, pitch, yaw, rates

    def heartbeat(self):
        ap = self.sim.autopilot
        base = (S.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | S.MAV_MODE_FLAG_STABILIZE_ENABLED
                | S.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
        if ap.guided:
            base |= S.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= S.MAV_MODE_FLAG_SAFETY_ARMED
        return _ENC.heartbeat_encode(S.MAV_TYPE_QUADROTOR, ap.dialect.autopilot, base, ap.mode,
                                     _SYSTEM_STATUS[ap.system_status], 3)

    def build(self, msg_id: int):
        """The message with this id, or None if the vehicle does not produce it."""
        sim = self.sim
        if msg_id == ID["HEARTBEAT"]:
            return self.heartbeat()
        if msg_id == ID["ATTITUDE"]:
            roll, pitch, yaw, r = self._attitude_ned()
            return _ENC.attitude_encode(self._boot_ms(), roll, pitch, yaw, r[0], r[1], r[2])
        if msg_id == ID["ATTITUDE_QUATERNION"]:
            q = frames.quat_world_to_ned(sim.vehicle.x[6:10])
            r = frames.flu_to_frd(sim.vehicle.x[10:13])
            return _ENC.attitude_quaternion_encode(self._boot_ms(), *q, r[0], r[1], r[2])
        if msg_id == ID["LOCAL_POSITION_NED"]:
            p, v = self._ned()
            return _ENC.local_position_ned_encode(self._boot_ms(), p[0], p[1], p[2], v[0], v[1], v[2])
        if msg_id == ID["GLOBAL_POSITION_INT"]:
            p, v = self._ned()
            lat, lon, alt = frames.ned_to_geodetic(self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m, p)
            hdg = int(round(math.degrees(self._attitude_ned()[2]) * 100)) % 36000
            return _ENC.global_position_int_encode(self._boot_ms(), _deg_e7(lat), _deg_e7(lon),
                                                   int(round(alt * 1000)), int(round(-p[2] * 1000)),
                                                   int(round(v[0] * 100)), int(round(v[1] * 100)),
                                                   int(round(v[2] * 100)), hdg)
        if msg_id == ID["HOME_POSITION"]:
            o = self.origin
            return _ENC.home_position_encode(_deg_e7(o.lat_deg), _deg_e7(o.lon_deg), int(round(o.alt_m * 1000)),
                                             0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0)
        if msg_id == ID["GPS_GLOBAL_ORIGIN"]:
            o = self.origin
            return _ENC.gps_global_origin_encode(_deg_e7(o.lat_deg), _deg_e7(o.lon_deg), int(round(o.alt_m * 1000)))
        if msg_id == ID["EXTENDED_SYS_STATE"]:
            landed = S.MAV_LANDED_STATE_ON_GROUND if sim.vehicle.landed else S.MAV_LANDED_STATE_IN_AIR
            return _ENC.extended_sys_state_encode(S.MAV_VTOL_STATE_UNDEFINED, landed)
        if msg_id == ID["SYS_STATUS"]:
            health = _SENSORS | _FENCE_HEALTHY | (_PREARM if sim.autopilot.prearm_ok(sim.t) else 0)
            errors = min(sim.bad_inputs, 65535)
            return _ENC.sys_status_encode(_SENSORS | _PREARM, _SENSORS | _PREARM, health,
                                          int(min(1000, sim.load_permille)), BATTERY_MV, -1, -1, 0, errors,
                                          0, 0, 0, 0)
        if msg_id == ID["ATTITUDE_TARGET"]:
            return self.attitude_target()
        if msg_id == ID["VFR_HUD"]:
            p, v = self._ned()
            heading = int(round(math.degrees(self._attitude_ned()[2]))) % 360
            throttle = int(round(100 * float(np.sum(sim.vehicle.x[13:17])) / sim.thrust_max_n))
            return _ENC.vfr_hud_encode(0.0, float(math.hypot(v[0], v[1])), heading, throttle,
                                       float(self.origin.alt_m - p[2]), float(-v[2]))
        if msg_id == ID["SCALED_IMU"]:
            # the accelerometer's filtered reading (sitl.accelerometer); the gyro as the vehicle's rates; no
            # magnetometer, the board at 25 degC
            ax, ay, az = scaled_imu_fields(sim.accelerometer.reading_flu)
            gx, gy, gz = scaled_gyro_fields(sim.vehicle.x[10:13])
            return _ENC.scaled_imu_encode(self._boot_ms(), ax, ay, az, gx, gy, gz, 0, 0, 0, 2500)
        if msg_id == ID["SYSTEM_TIME"]:
            return _ENC.system_time_encode(self.clock.time_ns() // 1000, self._boot_ms())
        if msg_id == ID["AUTOPILOT_VERSION"]:
            px4 = sim.dialect is PX4
            return _ENC.autopilot_version_encode(_PX4_CAPABILITIES if px4 else _CAPABILITIES,
                                                 PX4_FLIGHT_SW_VERSION if px4 else FLIGHT_SW_VERSION, 0, 0, 0,
                                                 [0] * 8, [0] * 8, [0] * 8, 0, 0, self.uid)
        return None

    def attitude_target(self):
        """ATTITUDE_TARGET: what the embedded controller is tracking (roll, pitch, yaw target; climb as thrust)."""
        sim = self.sim
        tr = sim.autopilot.translator
        q = frames.quat_world_to_ned(frames.quat_from_euler(tr.roll_t, tr.pitch_t, tr.yaw_t))
        flown = sim.flown
        rates = frames.flu_to_frd(np.array([0.0, 0.0, flown[3]]))
        if sim.dialect is PX4:   # the collective thrust flown (PX4: the attitude setpoint's), or the rotors' now
            thrust = float(sim.cmd[2] if sim.kind == ATTITUDE_THRUST else np.sum(sim.vehicle.x[13:17]))
            thrust /= sim.thrust_max_n
        else:
            climb = sim.climb_scale()
            thrust = climb_rate_to_thrust(float(flown[2]), climb.up_m_s, climb.down_m_s)
        return _ENC.attitude_target_encode(self._boot_ms(), 0, q, rates[0], rates[1], rates[2], thrust)
