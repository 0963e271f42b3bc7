"""`telemetry-bridge`: the vehicle's MAVLink telemetry -> Zenoh, so loggers and dashboards subscribe without
a second MAVLink client.

    telemetry-bridge --mavlink tcp:127.0.0.1:5760 --vehicle-id qball2_0 --zenoh-listen tcp/127.0.0.1:7450

It asks the vehicle for ATTITUDE and LOCAL_POSITION_NED (--rate-hz) and
SYS_STATUS (2 Hz), and publishes JSON on `{prefix}/{vehicle}/telemetry/<topic>`,
in this project's frames (converted by bridge.frames), every field named with
its unit:

- attitude:   {"t": CLOCK_REALTIME s, "frame": "W/FLU", "phi_rad", "theta_rad", "psi_rad",
               "p_rad_s", "q_rad_s", "r_rad_s"} (body rates FLU)
- position:   {"t", "frame": "W", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s"}
- mode:       {"t", "custom_mode", "name"} (ArduCopter's table), with each HEARTBEAT (1 Hz)
- armed:      {"t", "armed"}, with each HEARTBEAT
- battery:    {"t", "voltage_v", "current_a", "remaining_pct"} (null where the vehicle reports unknown)
- statustext: {"t", "severity", "text"}

Commands are never bridged back unless --allow-commands: then raw MAVLink
frames put on `{prefix}/{vehicle}/command/mavlink` are decoded, checked against
an allow-list (`command_verdict`) and sent on as this bridge's own frames (its
system id, its signature with --signing-key), each refusal counted by reason.
The default list lets through requests that change nothing a vehicle flies
(parameter and message reads, stream rates, COMMAND_LONG/INT for
SET/GET_MESSAGE_INTERVAL and REQUEST_MESSAGE); arming, mode changes, landing,
parameter writes and setpoints are denied unless named with --allow-message /
--allow-command. A frame must be one whole valid frame addressed to the
vehicle. Without --allow-commands nothing subscribes to that key.
"""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time

from bridge import cli, frames, mavlink_signing
from bridge.identities import companion_system
from bridge.keys import DEFAULT_PREFIX, VehicleKeys, default_vehicle_id
from bridge.mavlink_v2 import mavutil
from bridge.realtime import stop_flag_on_signals
from bridge.zenoh_session import add_zenoh_args, client_flags_from_args, open_session

M = mavutil.mavlink
TOPICS = ("attitude", "position", "mode", "armed", "battery", "statustext")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="telemetry-bridge", description=__doc__.splitlines()[0])
    ap.add_argument("--mavlink", default="tcp:127.0.0.1:5760", type=cli.mavlink_url,
                    help="the vehicle's MAVLink URL (pymavlink form)")
    ap.add_argument("--rate-hz", type=cli.number(0.1, 500.0), default=50.0, help="ATTITUDE and LOCAL_POSITION_NED rate")
    ap.add_argument("--vehicle-id", type=cli.key_chunk, default=default_vehicle_id())
    ap.add_argument("--key-prefix", type=cli.key_chunk, default=DEFAULT_PREFIX)
    ap.add_argument("--allow-commands", action="store_true",
                    help="forward MAVLink frames from {prefix}/{vehicle}/command/mavlink to the vehicle, "
                         "those the allow-list lets through")
    ap.add_argument("--allow-message", action="append", default=[], type=_message_name, metavar="NAME",
                    help="also let this message through (e.g. PARAM_SET, SET_MODE), repeatable")
    ap.add_argument("--allow-command", action="append", default=[], type=_command_name, metavar="NAME",
                    help="also let this MAV_CMD through in COMMAND_LONG/INT (e.g. COMPONENT_ARM_DISARM, DO_SET_MODE, "
                         "NAV_LAND), repeatable")
    mavlink_signing.key_file_arg(ap, "telemetry-bridge")
    ap.add_argument("--source-system", type=cli.integer(1, 255),
                    help="MAVLink system id (default: the vehicle's own, as a companion computer's component: what "
                         "MAV_OPTIONS bit 0 still hears; never outer-loop's; see bridge.identities)")
    ap.add_argument("--duration", type=cli.number(0.0, 1e7, above=True))
    ap.add_argument("--report", metavar="FILE", type=cli.out_file)
    add_zenoh_args(ap, default_listen=())
    return ap


# What --allow-commands lets through unless told more: reads and stream requests, nothing that flies.
DEFAULT_MESSAGES = frozenset({"COMMAND_LONG", "COMMAND_INT", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST",
                              "REQUEST_DATA_STREAM", "MISSION_REQUEST_LIST", "TIMESYNC"})
DEFAULT_COMMANDS = frozenset({M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE,
                              M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES})


def _message_name(text: str) -> str:
    name = text.upper()
    if not hasattr(M, f"MAVLINK_MSG_ID_{name}"):
        raise argparse.ArgumentTypeError(f"{text!r} is not a MAVLink message name")
    return name


def _command_name(text: str) -> int:
    name = text.upper().removeprefix("MAV_CMD_")
    value = getattr(M, f"MAV_CMD_{name}", None)
    if value is None:
        raise argparse.ArgumentTypeError(f"{text!r} is not a MAV_CMD name")
    return value


def command_verdict(msg, target_system: int, messages=DEFAULT_MESSAGES, commands=DEFAULT_COMMANDS) -> str | None:
    """None if the decoded frame may go to the vehicle, else why not (pure)."""
    kind = msg.get_type()
    if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
        return "not_a_frame"
    if kind not in messages:
        return "message_denied"
    if getattr(msg, "target_system", target_system) not in (0, target_system):
        return "not_for_the_vehicle"
    if kind in ("COMMAND_LONG", "COMMAND_INT") and msg.command not in commands:
        return "command_denied"
    return None


def topic_payloads(msg, t: float) -> list[tuple[str, dict]]:
    """The (topic, JSON-able dict) a MAVLink message received at t (CLOCK_REALTIME s) becomes (pure; most
    become none)."""
    kind = msg.get_type()
    if kind == "ATTITUDE":
        phi, theta, psi = frames.euler_ned_to_world(msg.roll, msg.pitch, msg.yaw)
        p, q, r = frames.frd_to_flu([msg.rollspeed, msg.pitchspeed, msg.yawspeed])
        return [("attitude", {"t": t, "frame": "W/FLU", "phi_rad": phi, "theta_rad": theta, "psi_rad": psi,
                              "p_rad_s": float(p), "q_rad_s": float(q), "r_rad_s": float(r)})]
    if kind == "LOCAL_POSITION_NED":
        x, y, z = frames.ned_to_world([msg.x, msg.y, msg.z])
        vx, vy, vz = frames.ned_to_world([msg.vx, msg.vy, msg.vz])
        return [("position", {"t": t, "frame": "W", "x_m": float(x), "y_m": float(y), "z_m": float(z),
                              "vx_m_s": float(vx), "vy_m_s": float(vy), "vz_m_s": float(vz)})]
    if kind == "HEARTBEAT":
        return [("mode", {"t": t, "custom_mode": msg.custom_mode,
                          "name": mavutil.mode_mapping_acm.get(msg.custom_mode, str(msg.custom_mode))}),
                ("armed", {"t": t, "armed": bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)})]
    if kind == "SYS_STATUS":
        return [("battery", {"t": t, "voltage_v": None if msg.voltage_battery == 65535 else msg.voltage_battery / 1e3,
                             "current_a": None if msg.current_battery == -1 else msg.current_battery / 100.0,
                             "remaining_pct": None if msg.battery_remaining == -1 else msg.battery_remaining})]
    if kind == "STATUSTEXT":
        return [("statustext", {"t": t, "severity": msg.severity, "text": msg.text})]
    return []


class TelemetryBridge:
    def __init__(self, args):
        self.args = args
        self.keys = VehicleKeys(args.vehicle_id, args.key_prefix)
        key = mavlink_signing.key_from_args(args)
        self.conn = mavutil.mavlink_connection(args.mavlink, source_system=args.source_system or 1,
                                               source_component=M.MAV_COMP_ID_ONBOARD_COMPUTER2, autoreconnect=False)
        if key is not None:
            mavlink_signing.sign_connection(self.conn, key, mavlink_signing.LINK_IDS["telemetry-bridge"])
        self.session = open_session(client_flags_from_args(args))
        self.pubs = {t: self.session.declare_publisher(self.keys.telemetry(t)) for t in TOPICS}
        self.counts = {t: 0 for t in TOPICS} | {"commands_forwarded": 0, "commands_refused": 0}
        self.refused: dict[str, int] = {}
        self.allowed_messages = DEFAULT_MESSAGES | set(args.allow_message)
        self.allowed_commands = DEFAULT_COMMANDS | set(args.allow_command)
        self.write_lock = threading.Lock()
        self.cmd_sub = None
        if args.allow_commands:
            self._checker = mavutil.mavlink.MAVLink(None)
            self.cmd_sub = self.session.declare_subscriber(f"{self.keys.root}/command/mavlink", self._on_command)

    def _on_command(self, sample) -> None:
        frame = bytes(sample.payload.to_bytes())
        try:
            msgs = self._checker.parse_buffer(frame) or []
        except Exception:   # pymavlink raises its own error types for a bad frame
            msgs = []
        why = "not_a_frame" if len(msgs) != 1 else command_verdict(
            msgs[0], self.conn.target_system or 1, self.allowed_messages, self.allowed_commands)
        if why is not None:
            self.counts["commands_refused"] += 1
            self.refused[why] = self.refused.get(why, 0) + 1
            return
        with self.write_lock:
            self.conn.mav.send(msgs[0])   # as this bridge's own frame: its ids, its sequence, its signature
        self.counts["commands_forwarded"] += 1

    def _request(self, msg_id: int, hz: float) -> None:
        with self.write_lock:
            self.conn.mav.command_long_send(self.conn.target_system, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                            msg_id, 1e6 / hz, 0, 0, 0, 0, 0)

    def run(self) -> int:
        args = self.args
        stop = stop_flag_on_signals()
        hb = self.conn.wait_heartbeat(timeout=10)
        if hb is None:
            print(f"telemetry-bridge: no HEARTBEAT on {args.mavlink}", file=sys.stderr)
            return 3
        try:   # speak as a component of the vehicle's own system (bridge.identities)
            self.conn.mav.srcSystem = companion_system(args.source_system, hb.get_srcSystem(), "telemetry-bridge")
        except ValueError as e:
            print(e, file=sys.stderr)
            return 2
        for msg_id, hz in ((M.MAVLINK_MSG_ID_ATTITUDE, args.rate_hz), (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, args.rate_hz),
                           (M.MAVLINK_MSG_ID_SYS_STATUS, 2.0)):
            self._request(msg_id, hz)
        print(f"telemetry-bridge: {args.mavlink} -> {self.keys.root}/telemetry/{{{','.join(TOPICS)}}}"
              f"{'; commands from ' + self.keys.root + '/command/mavlink' if args.allow_commands else ''}", flush=True)
        t_end = None if args.duration is None else time.monotonic() + args.duration
        next_hb = 0.0
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            if time.monotonic() >= next_hb:
                with self.write_lock:
                    self.conn.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                 M.MAV_STATE_ACTIVE)
                next_hb = time.monotonic() + 1.0
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is None or msg.get_srcSystem() != self.conn.target_system:
                continue
            for topic, payload in topic_payloads(msg, time.time()):
                self.pubs[topic].put(json.dumps(payload).encode())
                self.counts[topic] += 1
        if self.cmd_sub is not None:
            self.cmd_sub.undeclare()
        self.session.close()
        if args.report:
            with open(args.report, "w", encoding="utf-8") as f:
                json.dump({"counts": self.counts, "refused": self.refused,
                           "signing": mavlink_signing.counters(self.conn.mav)}, f, indent=2)
        print(f"telemetry-bridge: stopped; {self.counts}", flush=True)
        return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return cli.start("telemetry-bridge", lambda: TelemetryBridge(args)).run()


if __name__ == "__main__":
    sys.exit(main())
