"""The outer loop's MAVLink side: what a real autopilot flying attitude targets needs from a companion computer.

Its own heartbeat (1 Hz, as an onboard controller); waiting for the vehicle's,
whose autopilot type names the dialect its modes are spoken in
(bridge.autopilot_dialect: ArduCopter's GUIDED_NOGPS, PX4's OFFBOARD; any
other is refused); asking for the streams it uses (nothing is streamed
unasked); reading the parameters that set the command scale; modes; arming
with retries (a real autopilot refuses until its checks pass); setpoints;
landing. The vehicle counts as lost when no HEARTBEAT came for 3 s or when
the TCP link closed. Silence shorter than that (nothing at all for more than
`link_timeout_s`, while its streams run at >= 20 Hz) is a telemetry gap, not
a lost vehicle: a lossy radio link drops bursts of frames, and setpoints may
still get through; the caller decides what a gap means for its law.
"""
from __future__ import annotations

import math
from collections import Counter, deque

import numpy as np

from bridge import frames, imu, mavlink_signing
from bridge.autopilot_dialect import AutopilotDialect, dialect_of
from bridge.clock import SYSTEM
from bridge.identities import SYSTEM_IDS
from bridge.mavlink_v2 import mavutil
from bridge.plan_epoch import PLAN_BINDING, binding_value

M = mavutil.mavlink
MY_COMPONENT = M.MAV_COMP_ID_ONBOARD_COMPUTER
HEARTBEAT_LOST_S = 3.0
COMMAND_RESEND_S = 0.5   # a COMMAND_LONG without an ACK this long is sent again
IMU_PAIRING_MS = 30      # a SCALED_IMU is turned into W with an ATTITUDE at most this far from it


class VehicleLost(RuntimeError):
    pass


class Refused(RuntimeError):
    pass


UDP_DATAGRAMS_PER_READ = 256   # a poll's share of a UDP link (each datagram is one recv)


class ReadOnlyViolation(RuntimeError):
    """A command asked of a read-only (shadow) link."""


class Commander:
    def __init__(self, url: str, link_timeout_s: float = 0.5, source_system: int = SYSTEM_IDS["outer-loop"],
                 signing_key: bytes | None = None, clock=SYSTEM, connect=None):
        """`connect(source_system, source_component)`: the connection to use instead of opening `url` (the
        lockstep pipeline's socketpair, bridge.socket_link); `clock`: whose time the waits and time-outs
        run on (bridge.clock)."""
        self.url = url
        self.link_timeout_s = link_timeout_s
        self.clock = clock
        self.conn = connect(source_system, MY_COMPONENT) if connect is not None else mavutil.mavlink_connection(
            url, source_system=source_system, source_component=MY_COMPONENT, autoreconnect=False)
        if signing_key is not None:
            mavlink_signing.sign_connection(self.conn, signing_key, mavlink_signing.LINK_IDS["outer-loop"])
        self.refused_frames = 0       # BAD_DATA: corrupt, or (signing on) unsigned / badly signed
        self.bad_targets = 0          # ATTITUDE_TARGETs whose quaternion or thrust is not usable
        self.target = 1
        self.last_rx = 0.0
        self.last_heartbeat = 0.0
        self.custom_mode = -1
        self.autopilot = -1           # the vehicle's HEARTBEAT.autopilot (MAV_AUTOPILOT)
        self.dialect: AutopilotDialect | None = None   # its dialect, from wait_vehicle on
        self.armed = False
        self.landed: bool | None = None
        self.attitude = None          # (t_rx_monotonic, ATTITUDE message)
        # The accelerometer's readings not yet taken (outer_loop.inertial_check), (t_rx_realtime, message),
        # and the newest ATTITUDEs, to pair each with the attitude of its instant
        self.imu_reports: deque = deque(maxlen=64)
        self.attitudes: deque = deque(maxlen=16)
        self.unpaired_imu = 0         # readings with no ATTITUDE within IMU_PAIRING_MS of them
        # ATTITUDE_TARGETs not yet judged (outer_loop.target_watch), (t_rx_monotonic, message); a flood keeps
        # the newest
        self.target_reports: deque = deque(maxlen=64)
        self.others_heard: Counter = Counter()   # HEARTBEATs of other systems on this link, by system id
        self.params: dict[str, float] = {}
        # Parameters the command encoding was built on, and what changed since (ArduPilot broadcasts a
        # PARAM_VALUE whenever a parameter is set, by anyone).
        self.watched: dict[str, float] = {}
        self.changed_params: dict[str, float] = {}
        self.texts: deque = deque(maxlen=50)   # the newest STATUSTEXTs (the arming refusal's reason)
        self._wanted: set[str] = set()         # parameters asked for: the only ones kept
        self._next_heartbeat = 0.0
        self.closed = False
        # Shadow mode: HEARTBEAT and parameter reads only. Every path that would command the vehicle
        # goes through _may_command, so a bug in the caller fails loudly instead of flying.
        self.read_only = False
        self.idle = lambda: None      # called while waiting for answers (the loop drains its poses there)

    # -- link ------------------------------------------------------------------------------
    def wait_vehicle(self, timeout_s: float) -> AutopilotDialect:
        """The vehicle's first HEARTBEAT, and the dialect its autopilot type names (UnknownAutopilot for one
        this outer loop has none for: bridge.autopilot_dialect)."""
        t_end = self.clock.monotonic() + timeout_s
        while self.clock.monotonic() < t_end:
            self.send_heartbeat_if_due()
            self.poll()
            if self.last_heartbeat:
                self.dialect = dialect_of(self.autopilot)
                return self.dialect
            self.clock.sleep(0.05)
        raise VehicleLost(f"no HEARTBEAT from a vehicle on {self.url} within {timeout_s:g} s")

    def send_heartbeat_if_due(self) -> None:
        now = self.clock.monotonic()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            self.conn.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                         M.MAV_STATE_ACTIVE)

    def _read(self) -> list:
        """Every message that has arrived, with one non-blocking read (pymavlink's recv_match reads a
        frame in pieces, a system call each: too slow for a 500 Hz loop)."""
        if isinstance(self.conn, mavutil.mavudp):
            # pymavlink's own recv: it records who sent each datagram, which is where udpin replies go.
            out = []
            for _ in range(UDP_DATAGRAMS_PER_READ):
                data = self.conn.recv()
                if not data:
                    break
                out.extend(self.conn.mav.parse_buffer(data) or [])
            return out
        port = getattr(self.conn, "port", None)
        if port is None or not hasattr(port, "recv"):
            out = []
            while (msg := self.conn.recv_match(blocking=False)) is not None:
                out.append(msg)
            return out
        try:
            data = port.recv(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            self.closed = True
            return []
        if not data:
            self.closed = True   # the peer hung up
            return []
        return self.conn.mav.parse_buffer(data) or []

    def poll(self) -> list:
        """Read everything that has arrived; return it (the caller may look for ACKs)."""
        got = []
        for msg in self._read():
            if msg.get_srcSystem() != self.target and self.last_heartbeat:
                if msg.get_type() == "HEARTBEAT":
                    self.others_heard[msg.get_srcSystem()] += 1
                continue
            now = self.clock.monotonic()
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self.refused_frames += 1
                continue
            self.last_rx = now
            if kind == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.autopilot != M.MAV_AUTOPILOT_INVALID:
                self.target = msg.get_srcSystem()
                self.last_heartbeat = now
                self.custom_mode = msg.custom_mode
                self.autopilot = msg.autopilot
                self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == "ATTITUDE":
                self.attitude = (now, msg)
                self.attitudes.append(msg)
            elif kind == "SCALED_IMU":
                self.imu_reports.append((self.clock.time(), msg))
            elif kind == "ATTITUDE_TARGET":
                self.target_reports.append((now, msg))
            elif kind == "EXTENDED_SYS_STATE":
                self.landed = msg.landed_state == M.MAV_LANDED_STATE_ON_GROUND
            elif kind == "PARAM_VALUE" and (msg.param_id in self._wanted or msg.param_id in self.watched):
                value = msg.param_value if self.dialect is None else self.dialect.param_value(msg.param_value,
                                                                                              msg.param_type)
                self.params[msg.param_id] = value
                was = self.watched.get(msg.param_id)
                if was is not None and not _same(value, was):
                    self.changed_params[msg.param_id] = value
            elif kind == "STATUSTEXT":
                self.texts.append(msg.text)
            got.append(msg)
        return got

    def check_link(self) -> None:
        """Raise VehicleLost if the link closed or the vehicle's HEARTBEAT is gone."""
        now = self.clock.monotonic()
        if self.closed:
            raise VehicleLost(f"vehicle link {self.url} closed")
        if now - self.last_heartbeat > HEARTBEAT_LOST_S:
            raise VehicleLost(f"no vehicle HEARTBEAT for {now - self.last_heartbeat:.1f} s on {self.url}")

    def telemetry_gap(self) -> bool:
        """Nothing heard from the vehicle for more than link_timeout_s (but not yet lost)."""
        return self.clock.monotonic() - self.last_rx > self.link_timeout_s

    # -- set-up ------------------------------------------------------------------------------
    def request_stream(self, name: str, hz: float) -> None:
        msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")
        self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def read_params(self, names: list[str], timeout_s: float = 5.0) -> dict[str, float]:
        """The parameters that exist on the vehicle among names (absent ones are simply missing)."""
        t_end = self.clock.monotonic() + timeout_s
        self._wanted |= set(names)
        pending = set(names) - set(self.params)
        next_ask = 0.0
        while pending and self.clock.monotonic() < t_end:
            if self.clock.monotonic() >= next_ask:
                for n in pending:
                    self.conn.mav.param_request_read_send(self.target, 1, n.encode(), -1)
                next_ask = self.clock.monotonic() + 1.0
            self.send_heartbeat_if_due()
            self.poll()
            self.idle()
            pending -= set(self.params)
            self.clock.sleep(0.01)
        return {n: self.params[n] for n in names if n in self.params}

    def wait(self, seconds: float) -> None:
        """Sleep, keeping the link read, our heartbeat going and the caller's idle work done."""
        t_end = self.clock.monotonic() + seconds
        while self.clock.monotonic() < t_end:
            self.send_heartbeat_if_due()
            self.poll()
            self.idle()
            self.clock.sleep(0.01)

    def _may_command(self, what: str) -> None:
        if self.read_only:
            raise ReadOnlyViolation(f"read-only (shadow) link: refused to send {what}")

    def command(self, cmd: int, *params: float, timeout_s: float = 2.0) -> int:
        """COMMAND_LONG, waiting for its ACK; returns MAV_RESULT (or -1 on no answer). Sent again every
        COMMAND_RESEND_S without an answer, its confirmation field counting the retries, as the MAVLink
        command protocol has it: on a lossy link a command or its ACK can be lost."""
        self._may_command(f"COMMAND_LONG {cmd}")
        p = list(params) + [0.0] * (7 - len(params))
        t_end = self.clock.monotonic() + timeout_s
        confirmation, next_send = 0, 0.0
        while self.clock.monotonic() < t_end:
            if self.clock.monotonic() >= next_send and confirmation < 256:
                self.conn.mav.command_long_send(self.target, 1, cmd, confirmation, *p)
                confirmation += 1
                next_send = self.clock.monotonic() + COMMAND_RESEND_S
            for msg in self.poll():
                if msg.get_type() == "COMMAND_ACK" and msg.command == cmd:
                    return msg.result
            self.idle()
            self.clock.sleep(0.005)
        return -1

    def set_mode(self, custom_mode: int) -> None:
        """Ask for a mode (a heartbeat custom_mode, in the vehicle's dialect), waiting for the ACK."""
        result = self.command(M.MAV_CMD_DO_SET_MODE, *self.dialect.set_mode_params(custom_mode))
        if result != M.MAV_RESULT_ACCEPTED:
            raise Refused(f"mode {self.dialect.mode_name(custom_mode)} refused (MAV_RESULT {result})")
        self.custom_mode = custom_mode

    def arm(self, timeout_s: float) -> int:
        """Arm, retrying as a real autopilot needs until accepted or timeout; returns the attempts."""
        t_end = self.clock.monotonic() + timeout_s
        attempts = 0
        while self.clock.monotonic() < t_end:
            attempts += 1
            if self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED:
                self.armed = True
                return attempts
            self.wait(0.5)
        raise Refused(f"arming refused for {timeout_s:g} s ({attempts} attempts): "
                      f"{self.texts[-1] if self.texts else 'no reason given'}")

    # -- setpoints ---------------------------------------------------------------------------
    def send_attitude_target(self, t) -> None:
        self._may_command("SET_ATTITUDE_TARGET")
        self.conn.mav.set_attitude_target_send(0, self.target, 1, t.type_mask, list(t.q), *t.body_rates_frd,
                                               t.thrust)

    def send_direct(self, controls) -> None:
        self._may_command("SET_ACTUATOR_CONTROL_TARGET")
        self.conn.mav.set_actuator_control_target_send(0, 0, self.target, 1, list(controls))

    def send_plan_binding(self, plan_id: int) -> None:
        """The flight plan's id over MAVLink (bridge.plan_epoch: a simulator takes only this plan)."""
        self._may_command("NAMED_VALUE_INT")
        self.conn.mav.named_value_int_send(0, PLAN_BINDING.encode(), binding_value(plan_id))

    def land(self) -> None:
        """Ask for the dialect's landing mode, without waiting (the caller repeats it until the heartbeat says so)."""
        self._may_command("LAND")
        self.conn.mav.command_long_send(self.target, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                        *self.dialect.set_mode_params(self.dialect.land_mode), 0, 0, 0, 0)

    def attitude_w(self):
        """(phi, theta, psi, dphi, dtheta, dpsi) in W from the newest ATTITUDE, or None."""
        if self.attitude is None:
            return None
        a = self.attitude[1]
        phi, theta, psi = frames.euler_ned_to_world(a.roll, a.pitch, a.yaw)
        wx, wy, wz = frames.frd_to_flu(np.array([a.rollspeed, a.pitchspeed, a.yawspeed]))
        sphi, cphi = math.sin(phi), math.cos(phi)
        cth = max(math.cos(theta), 1e-6)
        tth = math.sin(theta) / cth
        return (phi, theta, psi, wx + sphi * tth * wy + cphi * tth * wz, cphi * wy - sphi * wz,
                (sphi * wy + cphi * wz) / cth)

    def imu_readings(self) -> list[tuple[float, float, np.ndarray, tuple]]:
        """The SCALED_IMUs received since the last call, each (t_rx_realtime, boot time [s], specific force
        [m/s^2, FLU], attitude (phi, theta, psi) in W of the ATTITUDE nearest it in boot time); one with no
        ATTITUDE within IMU_PAIRING_MS is dropped and counted."""
        out = []
        while self.imu_reports:
            t, m = self.imu_reports.popleft()
            near = min(self.attitudes, key=lambda a: abs(a.time_boot_ms - m.time_boot_ms), default=None)
            if near is None or abs(near.time_boot_ms - m.time_boot_ms) > IMU_PAIRING_MS:
                self.unpaired_imu += 1
                continue
            out.append((t, m.time_boot_ms / 1000.0, imu.specific_force_flu(m.xacc, m.yacc, m.zacc),
                        frames.euler_ned_to_world(near.roll, near.pitch, near.yaw)))
        return out

    def reported_targets_w(self) -> list[tuple[float, float, float, float]]:
        """The ATTITUDE_TARGETs received since the last call, each (t_rx_monotonic, roll, pitch [rad] in W,
        thrust); the ones whose quaternion is not a finite unit quaternion are dropped and counted."""
        out = []
        while self.target_reports:
            t, m = self.target_reports.popleft()
            q = np.array(m.q, dtype=float)
            n = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else math.nan
            if not (abs(n - 1.0) < 1e-3 and math.isfinite(m.thrust)):
                self.bad_targets += 1
                continue
            roll, pitch, _ = frames.euler_ned_to_world(*frames.euler_from_quat(q / n))
            out.append((t, roll, pitch, float(m.thrust)))
        return out

    def watch(self, values: dict[str, float]) -> None:
        """From now on, any PARAM_VALUE that differs from these values is recorded in changed_params."""
        self.watched = dict(values)
        self.changed_params = {}

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass


def _same(a: float, b: float) -> bool:
    """Equal as a float32 parameter can be (the wire carries float32)."""
    return abs(a - b) <= 1e-6 * max(1.0, abs(b))
