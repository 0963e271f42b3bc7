"""The vehicle's side of MAVLink: what it answers, what it streams, what it refuses.

One handler per message type, as ArduCopter's GCS_MAVLINK does it:
COMMAND_LONG / COMMAND_INT (ACKed when addressed to us or to component 0),
SET_MODE, the parameter protocol, TIMESYNC, the (empty) mission protocol,
REQUEST_DATA_STREAM, SET_ATTITUDE_TARGET and SET_ACTUATOR_CONTROL_TARGET.
Message intervals are per peer, as ArduPilot's are per channel, and in
simulation time. Everything refused is counted by reason (`rejected`); the
link layer counts what never parsed (bridge.mavlink_endpoint).

With MAV_OPTIONS bit 0 set, only the ground station (MAV_GCS_SYSID) and the
vehicle's own system are heard (ArduPilot's accept_packet): anyone else's
frames are dropped unanswered and counted by sender.

Every field a handler uses is range-checked before use (a message id must fit
the uint16 of MESSAGE_INTERVAL, an interval the int32 it is answered in), and
refused with the ACK ArduPilot would send. Behind those checks, a handler that
still raises is counted as `handler_error` with the message's name and the
frame is dropped: one hostile frame never stops the vehicle.
"""
from __future__ import annotations

import math
from collections import Counter

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge import actuator_target, attitude_target
from bridge.autopilot_dialect import PX4
from bridge.plan_epoch import PLAN_BINDING
from bridge.external_nav import pose_of_message
from sitl import mavlink_ftp
from sitl.autopilot import WARNING, CommandRefused
from sitl.params import MAV_OPTIONS_GCS_SYSID_ENFORCE, SetRefused
from sitl.telemetry import ID, REQUESTABLE, STREAM_GROUPS, STREAMABLE

M = mavlink
_ENC = mavlink.MAVLink(None)
MIN_INTERVAL_US = 2000           # 500 Hz: the loop rate, the fastest anything can stream
MAX_INTERVAL_US = 60_000_000     # ArduPilot caps a requested interval at 60 s
MAX_MESSAGE_INTERVAL_ID = 0xFFFF  # MESSAGE_INTERVAL carries the id as uint16 (ArduPilot refuses larger ids)
PARAMS_PER_STEP = 8              # a PARAM_REQUEST_LIST is answered over a few steps, not in one burst
POSITION_TARGET_NOTICE_S = 5.0   # a STATUSTEXT about unflown position targets at most this often
ACCEPTED, DENIED, FAILED, UNSUPPORTED = (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_FAILED,
                                         M.MAV_RESULT_UNSUPPORTED)


class MavlinkServer:
    def __init__(self, sim, endpoint, telemetry, sysid: int, compid: int = 1):
        self.sim = sim
        self.ep = endpoint
        self.tm = telemetry
        self.sysid = sysid
        self.compid = compid
        self.rejected: Counter = Counter()
        self.handled: Counter = Counter()
        self.refused_sources: Counter = Counter()   # system id -> frames refused under MAV_OPTIONS bit 0
        self._param_queue: dict[int, tuple] = {}   # id(peer) -> (peer, next index)
        self._last_heartbeat_t = -math.inf
        self._handlers = {
            "COMMAND_LONG": self._command_long, "COMMAND_INT": self._command_int,
            "SET_MODE": self._set_mode, "PARAM_REQUEST_LIST": self._param_request_list,
            "PARAM_REQUEST_READ": self._param_request_read, "PARAM_SET": self._param_set,
            "TIMESYNC": self._timesync, "MISSION_REQUEST_LIST": self._mission_request_list,
            "MISSION_COUNT": self._mission_count, "MISSION_CLEAR_ALL": self._mission_clear_all,
            "REQUEST_DATA_STREAM": self._request_data_stream,
            "SET_ATTITUDE_TARGET": self._set_attitude_target,
            "SET_ACTUATOR_CONTROL_TARGET": self._set_actuator_control_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._position_target,
            "SET_POSITION_TARGET_GLOBAL_INT": self._position_target,
            "VISION_POSITION_ESTIMATE": self._external_nav, "ATT_POS_MOCAP": self._external_nav,
            "SET_GPS_GLOBAL_ORIGIN": self._set_gps_global_origin,
            "FILE_TRANSFER_PROTOCOL": self._file_transfer, "NAMED_VALUE_INT": self._named_value_int,
        }
        # Who armed the vehicle last ((system, component)), and the flight plan it announced over MAVLink
        # (NAMED_VALUE_INT PLAN_BINDING): sitl times scenario events only from the plan of that id.
        self.commander: tuple[int, int] | None = None
        self._position_notice_t = -math.inf
        self.bound_plan_id: int | None = None
        # CLOCK_REALTIME [s] -> simulation time; set by the process (it owns the clock). External
        # navigation poses are stamped on the realtime clock, as sitl stamps its mocap poses.
        self.sim_time_of_realtime = lambda t_rt: math.nan

    # -- addressing -------------------------------------------------------------------
    def _for_us(self, msg, component_field: str | None = "target_component") -> bool:
        ts = msg.target_system
        tc = getattr(msg, component_field) if component_field else 0
        return ts in (0, self.sysid) and tc in (0, self.compid)

    def _source_accepted(self, msg) -> bool:
        """ArduPilot's GCS_MAVLINK::accept_packet: our own system, the ground station (MAV_GCS_SYSID), a radio's
        own messages; anyone else only while MAV_OPTIONS bit 0 (GCS_SYSID_ENFORCE) is clear."""
        src = msg.get_srcSystem()
        params = self.sim.params
        if "MAV_GCS_SYSID" not in params.specs:   # PX4: no such option, every sender is heard
            return True
        if src == self.sysid or src == int(params["MAV_GCS_SYSID"]):
            return True
        if msg.get_msgId() in (M.MAVLINK_MSG_ID_RADIO, M.MAVLINK_MSG_ID_RADIO_STATUS):
            return True
        return not int(params["MAV_OPTIONS"]) & MAV_OPTIONS_GCS_SYSID_ENFORCE

    def handle(self, peer, msg) -> None:
        if not self._source_accepted(msg):   # dropped unanswered, as ArduPilot drops it; counted by sender
            self._reject("not_from_gcs")
            self.refused_sources[msg.get_srcSystem()] += 1
            return
        kind = msg.get_type()
        handler = self._handlers.get(kind)
        if handler is None:
            self.handled["ignored"] += 1   # a message we do not act on (a GCS heartbeat, say)
            return
        self.handled[kind] += 1
        try:
            handler(peer, msg)
        except Exception:  # noqa: BLE001 - a bug met by a hostile frame must not stop the vehicle
            self._reject(f"handler_error:{kind}")

    def _send(self, peer, msg) -> None:
        self.ep.send(peer, msg)

    def _reject(self, reason: str) -> None:
        self.rejected[reason] += 1

    # -- external navigation ------------------------------------------------------------
    def _external_nav(self, peer, m) -> None:
        try:
            t_rt, p_w, yaw = pose_of_message(m)
        except ValueError:
            self._reject("external_nav_invalid")
            return
        if not (math.isfinite(t_rt) and np.all(np.isfinite(p_w)) and math.isfinite(yaw)):
            self._reject("external_nav_nonfinite")
            return
        self.sim.external_nav.receive(m.get_type(), self.sim_time_of_realtime(t_rt), p_w, yaw, self.sim.t)

    def _set_gps_global_origin(self, peer, m) -> None:
        """sitl's EKF origin is its home (--origin), set at boot as a GPS would set it: as ArduPilot does
        with an origin already set, a new one is dropped without an answer (REQUEST_MESSAGE tells it)."""
        if not (abs(m.latitude) <= 900_000_000 and abs(m.longitude) <= 1_800_000_000):
            self._reject("origin_out_of_range")

    # -- commands ---------------------------------------------------------------------
    def _command_long(self, peer, m) -> None:
        if not self._for_us(m):
            self._reject("not_for_us")
            return
        self._command(peer, m, m.command, (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7))

    def _command_int(self, peer, m) -> None:
        if not self._for_us(m):
            self._reject("not_for_us")
            return
        self._command(peer, m, m.command, (m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z))

    def _ack(self, peer, m, command: int, result: int) -> None:
        self._send(peer, _ENC.command_ack_encode(command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))

    def _command(self, peer, m, command: int, p) -> None:
        sim, ap = self.sim, self.sim.autopilot
        used = {M.MAV_CMD_COMPONENT_ARM_DISARM: 2, M.MAV_CMD_DO_SET_MODE: 2, M.MAV_CMD_SET_MESSAGE_INTERVAL: 2,
                M.MAV_CMD_REQUEST_MESSAGE: 1, M.MAV_CMD_GET_MESSAGE_INTERVAL: 1}.get(command, 0)
        if not all(math.isfinite(v) for v in p[:used]):
            self._reject("non_finite_field")
            self._ack(peer, m, command, DENIED)
            return
        result = ACCEPTED
        try:
            if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
                if p[0] == 1:
                    ap.arm(sim.t, p[1])
                    commander = (m.get_srcSystem(), m.get_srcComponent())
                    if commander != self.commander:   # a new commander: its plan is still to come
                        self.commander, self.bound_plan_id = commander, None
                elif p[0] == 0:
                    ap.disarm(sim.t, sim.vehicle.landed, p[1])
                else:
                    result = DENIED
            elif command == M.MAV_CMD_DO_SET_MODE:
                mode = _requested_mode(ap.dialect, p[1], p[2])
                if int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and mode is not None:
                    ap.set_mode(mode, sim.t)
                else:
                    result = DENIED
            elif command == M.MAV_CMD_NAV_LAND:
                ap.set_mode(ap.dialect.land_mode, sim.t)
            elif command == M.MAV_CMD_NAV_TAKEOFF:
                ap.refuse(f"Takeoff: needs a position controller; fly up in {ap.dialect.mode_name(ap.dialect.flown_mode)}")
            elif command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                msg_id = _message_id(p[0])
                result = DENIED if msg_id is None else self._set_interval(peer, msg_id, p[1])
                if msg_id is None:
                    self._reject("message_id_out_of_range")
            elif command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
                msg_id = _message_id(p[0])
                if msg_id is None:   # ArduPilot: FAILED, and no MESSAGE_INTERVAL it could not encode
                    self._reject("message_id_out_of_range")
                    result = FAILED
                else:
                    self._send_interval(peer, msg_id)
            elif command == M.MAV_CMD_REQUEST_MESSAGE:
                msg_id = _message_id(p[0])
                result = ACCEPTED if msg_id in REQUESTABLE or msg_id == ID["HEARTBEAT"] else DENIED
                self._ack(peer, m, command, result)
                if result == ACCEPTED:
                    self._send(peer, self.tm.build(msg_id))
                return
            elif command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                self._ack(peer, m, command, ACCEPTED)
                self._send(peer, self.tm.build(ID["AUTOPILOT_VERSION"]))
                return
            else:
                self._reject("unsupported_command")
                result = UNSUPPORTED
        except CommandRefused:
            result = FAILED
        self._ack(peer, m, command, result)

    def _set_mode(self, peer, m) -> None:
        if m.target_system != self.sysid:
            self._reject("not_for_us")
            return
        result = ACCEPTED
        try:
            ap = self.sim.autopilot
            if m.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                ap.set_mode(m.custom_mode, self.sim.t)
            else:
                result = DENIED
        except CommandRefused:
            result = FAILED
        self._ack(peer, m, M.MAV_CMD_DO_SET_MODE, result)

    # -- streams ----------------------------------------------------------------------
    def _set_interval(self, peer, msg_id: int, interval_us: float) -> int:
        if msg_id not in STREAMABLE:
            self._reject("unstreamable_message")
            return DENIED
        if interval_us == -1 or interval_us == 0:   # -1 off; 0 "default", which is off here
            peer.streams.pop(msg_id, None)
            return ACCEPTED
        if interval_us < 0:
            self._reject("interval_out_of_range")
            return DENIED
        interval_ns = int(min(max(interval_us, MIN_INTERVAL_US), MAX_INTERVAL_US) * 1000)
        peer.streams[msg_id] = [interval_ns, self.sim.t_ns]
        return ACCEPTED

    def _send_interval(self, peer, msg_id: int) -> None:
        s = peer.streams.get(msg_id)
        interval = -1 if s is None else s[0] // 1000
        self._send(peer, _ENC.message_interval_encode(msg_id, interval))

    def _request_data_stream(self, peer, m) -> None:
        if not self._for_us(m):
            self._reject("not_for_us")
            return
        groups = STREAM_GROUPS.keys() if m.req_stream_id == M.MAV_DATA_STREAM_ALL else [m.req_stream_id]
        for g in groups:
            for msg_id in STREAM_GROUPS.get(g, ()):
                if m.start_stop == 0 or m.req_message_rate == 0:
                    peer.streams.pop(msg_id, None)
                else:
                    self._set_interval(peer, msg_id, 1e6 / m.req_message_rate)

    def send_streams(self) -> None:
        """Everything due on every peer, each message built at most once per step."""
        now = self.sim.t_ns
        built: dict[int, object] = {}
        for peer in self.ep.peers():
            for msg_id, s in peer.streams.items():
                if now >= s[1]:
                    # Keep the phase (next = due + interval) unless we fell a whole interval behind.
                    s[1] = s[1] + s[0] if now - s[1] < s[0] else now + s[0]
                    if msg_id not in built:
                        built[msg_id] = self.tm.build(msg_id)
                    self._send(peer, built[msg_id])
            self._send_params(peer)

    def send_heartbeat_if_due(self) -> None:
        if self.sim.t - self._last_heartbeat_t >= 1.0:
            self._last_heartbeat_t = self.sim.t
            self.ep.broadcast(self.tm.heartbeat())

    def statustext(self, severity: int, text: str) -> None:
        # STATUSTEXT holds 50 characters; longer texts go out in chunks as ArduPilot does not, so trim.
        self.ep.broadcast(_ENC.statustext_encode(severity, text[:50].encode()))

    # -- parameters -------------------------------------------------------------------
    def _param_value(self, name: str):
        store = self.sim.params
        spec = store.specs[name]
        wire = self.sim.dialect.param_wire(store[name], spec.ptype)   # PX4's integers travel byte-wise
        return _ENC.param_value_encode(name.encode(), wire, spec.ptype, len(store), store.index(name))

    def _param_request_list(self, peer, m) -> None:
        if not self._for_us(m):
            self._reject("not_for_us")
            return
        self._param_queue[id(peer)] = (peer, 0)

    def _send_params(self, peer) -> None:
        entry = self._param_queue.get(id(peer))
        if entry is None:
            return
        _, i = entry
        names = self.sim.params.names
        for name in names[i:i + PARAMS_PER_STEP]:
            self._send(peer, self._param_value(name))
        i += PARAMS_PER_STEP
        if i >= len(names):
            del self._param_queue[id(peer)]
        else:
            self._param_queue[id(peer)] = (peer, i)

    def _param_request_read(self, peer, m) -> None:
        if not self._for_us(m):
            self._reject("not_for_us")
            return
        store = self.sim.params
        if m.param_index >= 0:
            if m.param_index >= len(store):
                self._reject("unknown_parameter")
                return
            name = store.names[m.param_index]
        else:
            name = m.param_id
            if name not in store.specs:
                self._reject("unknown_parameter")
                return
        self._send(peer, self._param_value(name))

    def _param_set(self, peer, m) -> None:
        if not self._for_us(m):
            self._reject("not_for_us")
            return
        name = m.param_id
        spec = self.sim.params.specs.get(name)
        value = m.param_value if spec is None else self.sim.dialect.param_value(m.param_value, spec.ptype)
        try:
            self.sim.params.set(name, value)
        except SetRefused:
            # No STATUSTEXT: a flood of bad sets must not become a flood to every client.
            self._reject("parameter_refused")
            if name in self.sim.params.specs:   # the unchanged value, so the client knows
                self._send(peer, self._param_value(name))
            return
        self.ep.broadcast(self._param_value(name))

    def _named_value_int(self, peer, m) -> None:
        """PLAN_BINDING: the id of the flight plan (bridge.plan_epoch) whose trajectory zero times the scenario's
        events; taken only from the system and component that armed the vehicle."""
        if m.name != PLAN_BINDING:
            return   # someone's named value: nothing to do with it, as ArduPilot hands it to its scripts
        if (m.get_srcSystem(), m.get_srcComponent()) != self.commander:
            self._reject("plan_binding_not_from_commander")
            return
        self.bound_plan_id = m.value & 0xFFFF_FFFF

    # -- time and missions ------------------------------------------------------------
    def _timesync(self, peer, m) -> None:
        if m.tc1 == 0:  # a request: answer with our time in tc1 and theirs in ts1
            self._send(peer, _ENC.timesync_encode(self.sim.t_ns, m.ts1))

    def _file_transfer(self, peer, m) -> None:
        """MAVLink FTP: no files here (sitl.mavlink_ftp), so a ground station falls back at once."""
        if m.target_network != 0 or not self._for_us(m):
            self._reject("not_for_us")
            return
        answer = mavlink_ftp.reply(m.payload)
        if answer is None:
            self._reject("ftp_not_a_request")
            return
        self._send(peer, _ENC.file_transfer_protocol_encode(0, m.get_srcSystem(), m.get_srcComponent(),
                                                            list(answer)))

    def _mission_request_list(self, peer, m) -> None:
        if self._for_us(m):
            self._send(peer, _ENC.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), 0,
                                                       getattr(m, "mission_type", 0)))

    def _mission_count(self, peer, m) -> None:
        if self._for_us(m):  # an upload: this vehicle flies no missions
            self._send(peer, _ENC.mission_ack_encode(m.get_srcSystem(), m.get_srcComponent(),
                                                     M.MAV_MISSION_UNSUPPORTED, getattr(m, "mission_type", 0)))

    def _mission_clear_all(self, peer, m) -> None:
        if self._for_us(m):
            self._send(peer, _ENC.mission_ack_encode(m.get_srcSystem(), m.get_srcComponent(),
                                                     M.MAV_MISSION_ACCEPTED, getattr(m, "mission_type", 0)))

    # -- setpoints --------------------------------------------------------------------
    def _set_attitude_target(self, peer, m) -> None:
        if not self._for_us(m):
            self._reject("not_for_us")
            return
        msg = attitude_target.AttitudeTarget(m.type_mask, tuple(m.q),
                                             (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate), m.thrust)
        reason = self.sim.autopilot.wire_target(msg, self.sim.t)   # each autopilot reads it its own way
        if reason is not None:
            self._reject(reason)

    def _position_target(self, peer, m) -> None:
        """Not flown: sitl has no position controller (the outer loop is the position controller). Counted,
        and said in a STATUSTEXT at most every POSITION_TARGET_NOTICE_S, so a client that starts with one is
        told why the vehicle does not move, without a flood."""
        if not self._for_us(m):
            self._reject("not_for_us")
            return
        self._reject("position_target_not_flown")
        if self.sim.t >= self._position_notice_t + POSITION_TARGET_NOTICE_S:
            self._position_notice_t = self.sim.t
            self.statustext(WARNING, "Position targets not flown: SET_ATTITUDE_TARGET")

    def _set_actuator_control_target(self, peer, m) -> None:
        if not self._for_us(m):
            self._reject("not_for_us")
            return
        try:
            thrust, torque = actuator_target.decode(m.group_mlx, m.controls, self.sim.direct_scale())
        except actuator_target.RejectedControls as e:
            self._reject("actuator_target_nonfinite" if "non-finite" in str(e) else "actuator_target_invalid")
            self.sim.autopilot.reject_target()
            return
        self.sim.autopilot.direct_target((thrust, *torque), self.sim.t)

    def counters(self) -> dict:
        return {"rejected": dict(self.rejected), "handled": dict(self.handled),
                "refused_sources": {str(k): v for k, v in self.refused_sources.items()}}


def _requested_mode(dialect, param2: float, param3: float) -> int | None:
    """The custom mode DO_SET_MODE asks for in the vehicle's dialect, or None when a field it reads is not a
    whole number a mode can be (ArduPilot reads param2; PX4 param2 and param3, its main and sub mode bytes)."""
    fields = (param2, param3) if dialect is PX4 else (param2,)
    if not all(math.isfinite(v) and v == int(v) and 0 <= v <= (0xFF if dialect is PX4 else 0xFFFF_FFFF)
               for v in fields):
        return None
    return dialect.custom_mode_of(param2, param3)


def _message_id(value: float) -> int | None:
    """A command parameter that names a message: an integer id MESSAGE_INTERVAL can carry, or None."""
    if not (math.isfinite(value) and value == int(value) and 0 <= value <= MAX_MESSAGE_INTERVAL_ID):
        return None
    return int(value)
