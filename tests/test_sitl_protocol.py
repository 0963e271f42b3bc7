"""The MAVLink surface of the live `sitl`, as an ArduCopter client sees it: pymavlink on loopback against the
process, and (the flights) against its own code in lockstep (tools.flights.lockstep: a socketpair, simulated time)."""
from __future__ import annotations

import json
import math
import signal
import time

import numpy as np
import pytest
from pymavlink import mavutil

from bridge import actuator_target, attitude_target, frames
from bridge.keys import VehicleKeys
from bridge.zenoh_session import ZenohFlags, open_session
from tests.sitl_harness import arm_with_retries, command, report, set_interval, set_mode, set_param, sitl
from tools.flights.lockstep import LockstepSitl

M = mavutil.mavlink


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sitl")
    with sitl(tmp, "--warmup", "2", "--tlog", str(tmp / "run.tlog"), "--report", str(tmp / "report.json")) as v:
        v.tmp = tmp
        yield v


@pytest.fixture
def client(vehicle):
    m = vehicle.connect()
    yield m
    m.close()


def recv(m, kind: str, timeout: float = 3.0, cond=lambda msg: True):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        msg = m.recv_match(type=kind, blocking=True, timeout=max(0.01, t_end - time.monotonic()))
        if msg is not None and cond(msg):
            return msg
    return None


def latest(m, kind: str, timeout: float = 3.0):
    """The newest message of a kind: what is queued is drained, so a stale one is never read."""
    last = None
    while (msg := m.recv_match(blocking=False)) is not None:
        if msg.get_type() == kind:
            last = msg
    return last if last is not None else recv(m, kind, timeout)


def test_takeoff_and_position_targets_are_refused_with_a_reason(client):
    """Only attitude targets are flown (README): a MAVSDK-style take-off fails with a STATUSTEXT saying why, and a
    position target is not flown, counted, and said once (not once per setpoint)."""
    ack = command(client, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0)
    assert ack is not None and ack.result == M.MAV_RESULT_FAILED
    assert recv(client, "STATUSTEXT", cond=lambda t: t.text.startswith("Takeoff")) is not None
    for _ in range(5):
        client.mav.set_position_target_local_ned_send(0, client.target_system, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                      1.0, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0, 0)
    first = recv(client, "STATUSTEXT", 10.0, cond=lambda t: t.text.startswith("Position targets not flown"))
    assert first is not None and first.severity == M.MAV_SEVERITY_WARNING
    # the other four came within the same few milliseconds: no second notice for them
    assert recv(client, "STATUSTEXT", 1.5, cond=lambda t: t.text.startswith("Position targets not flown")) is None


def test_heartbeat_reads_as_a_disarmed_arducopter_in_stabilize(client):
    hb = client.messages["HEARTBEAT"]
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == 0 and client.flightmode == "STABILIZE"
    assert hb.system_status == M.MAV_STATE_STANDBY


def test_parameter_list_is_complete_and_indexed(client):
    client.mav.param_request_list_send(client.target_system, 1)
    seen = {}
    t_end = time.monotonic() + 5
    while time.monotonic() < t_end:
        pv = recv(client, "PARAM_VALUE", 1.0)
        if pv is None:
            break
        seen[pv.param_index] = pv
        if len(seen) == pv.param_count:
            break
    count = next(iter(seen.values())).param_count
    assert sorted(seen) == list(range(count))
    names = {pv.param_id: pv.param_value for pv in seen.values()}
    for name in ("ANGLE_MAX", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "GUID_TIMEOUT", "GUID_OPTIONS", "MAV_SYSID"):
        assert name in names
    assert names["WPNAV_SPEED_UP"] == 250.0 and names["MAV_SYSID"] == 1


def test_parameter_set_is_echoed_and_bad_values_are_refused(client):
    set_param(client, "WPNAV_SPEED_DN", 120.0)
    set_param(client, "WPNAV_SPEED_DN", 150.0)
    for name, value in (("WPNAV_SPEED_UP", 5000.0), ("WPNAV_SPEED_UP", float("nan")), ("MAV_SYSID", 7.0)):
        client.mav.param_set_send(client.target_system, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
        pv = recv(client, "PARAM_VALUE", cond=lambda p, name=name: p.param_id == name)
        assert pv is not None and pv.param_value == {"WPNAV_SPEED_UP": 250.0, "MAV_SYSID": 1.0}[name]


def test_commands_are_acked_when_addressed_to_us_or_component_zero(client):
    ack = command(client, M.MAV_CMD_DO_SET_SERVO, 1, 1500)
    assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED
    client.mav.command_long_send(client.target_system, 0, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                 M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    ack = recv(client, "COMMAND_ACK", cond=lambda a: a.command == M.MAV_CMD_REQUEST_MESSAGE)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    av = recv(client, "AUTOPILOT_VERSION")
    assert av is not None and av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    # Addressed to another system: not ours to answer.
    client.mav.command_long_send(42, 1, M.MAV_CMD_DO_SET_SERVO, 0, 1, 1500, 0, 0, 0, 0, 0)
    assert recv(client, "COMMAND_ACK", 1.0, cond=lambda a: a.command == M.MAV_CMD_DO_SET_SERVO) is None


def test_message_interval_is_honoured_up_to_500_hz(client):
    set_interval(client, "ATTITUDE", 500)
    stamps = []
    t_end = time.monotonic() + 2.5
    while time.monotonic() < t_end:
        msg = client.recv_match(type="ATTITUDE", blocking=True, timeout=0.5)
        if msg is not None:
            stamps.append(msg.time_boot_ms)
    set_interval(client, "ATTITUDE", 10)
    s = np.array(stamps[50:])   # skip the ones queued before the change
    rate = (len(s) - 1) / ((s[-1] - s[0]) / 1e3)
    assert rate == pytest.approx(500, rel=0.05)
    client.mav.command_long_send(client.target_system, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                 M.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0)
    mi = recv(client, "MESSAGE_INTERVAL", cond=lambda x: x.message_id == M.MAVLINK_MSG_ID_ATTITUDE)
    assert mi is not None and mi.interval_us == 100_000


def test_timesync_missions_home_and_health(client):
    client.mav.timesync_send(0, 123456789)
    ts = recv(client, "TIMESYNC", cond=lambda x: x.ts1 == 123456789)
    assert ts is not None and ts.tc1 > 0
    client.mav.mission_request_list_send(client.target_system, 1)
    mc = recv(client, "MISSION_COUNT")
    assert mc is not None and mc.count == 0
    for name in ("HOME_POSITION", "SYS_STATUS", "GLOBAL_POSITION_INT"):
        client.mav.command_long_send(client.target_system, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                     getattr(M, f"MAVLINK_MSG_ID_{name}"), 0, 0, 0, 0, 0, 0)
    home = recv(client, "HOME_POSITION")
    assert home is not None and (home.latitude, home.longitude) == (-353632610, 1491652300)
    pos = recv(client, "GLOBAL_POSITION_INT")
    assert pos is not None and abs(pos.lat - home.latitude) <= 1 and pos.relative_alt == 0
    time.sleep(max(0.0, 2.2 - pos.time_boot_ms / 1e3))   # past the warm-up
    client.mav.command_long_send(client.target_system, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                 M.MAVLINK_MSG_ID_SYS_STATUS, 0, 0, 0, 0, 0, 0)
    st = recv(client, "SYS_STATUS", cond=lambda s: s.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
    assert st is not None
    # every present sensor healthy, and the absent fence healthy too, as ArduPilot reports it (no "fence breach")
    fence = M.MAV_SYS_STATUS_GEOFENCE
    assert st.onboard_control_sensors_health == st.onboard_control_sensors_present | fence
    assert not st.onboard_control_sensors_present & fence and not st.onboard_control_sensors_enabled & fence


def test_mavlink_ftp_gets_the_answers_of_a_vehicle_without_files(client):
    """A ground station asking for @PARAM/param.pck (MAVProxy does, before PARAM_REQUEST_LIST) hears at once
    that there is no such file, with the request's seq + 1 and opcode; a session reset is acknowledged, an
    unknown opcode named as such, and an ACK sent to the vehicle is not answered."""
    from sitl import mavlink_ftp as ftp

    def ask(seq, opcode, data=b"", answered=True):
        head = ftp.HEADER.pack(seq, 3, opcode, len(data), 0, 0, 0, 0)
        client.mav.file_transfer_protocol_send(0, client.target_system, 1,
                                               list((head + data).ljust(ftp.PAYLOAD_SIZE, b"\0")))
        msg = recv(client, "FILE_TRANSFER_PROTOCOL", timeout=2.0 if answered else 0.5)
        if msg is None:
            return None
        assert (msg.target_system, msg.target_component) == (client.mav.srcSystem, client.mav.srcComponent)
        return ftp.HEADER.unpack_from(bytes(msg.payload)), bytes(msg.payload)[ftp.HEADER.size:]

    (seq, session, opcode, size, req, *_), data = ask(7, ftp.OPEN_FILE_RO, b"@PARAM/param.pck")
    assert (seq, session, opcode, size, req, data[0]) == (8, 3, ftp.NAK, 1, ftp.OPEN_FILE_RO, ftp.ERR_FILE_NOT_FOUND)
    (seq, _, opcode, size, req, *_), _ = ask(0xFFFF, ftp.RESET_SESSIONS)
    assert (seq, opcode, size, req) == (0, ftp.ACK, 0, ftp.RESET_SESSIONS)
    (_, _, opcode, _, req, *_), data = ask(1, 99)
    assert (opcode, req, data[0]) == (ftp.NAK, 99, ftp.ERR_UNKNOWN_COMMAND)
    assert ask(2, ftp.ACK, answered=False) is None


def test_arming_refused_in_land_then_accepted_and_disarmed(client):
    set_mode(client, "LAND")
    ack = command(client, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_FAILED
    assert recv(client, "STATUSTEXT", cond=lambda s: "not armable" in s.text) is not None
    set_mode(client, "STABILIZE")
    arm_with_retries(client)
    client.wait_heartbeat()
    client.wait_heartbeat()
    assert client.motors_armed()
    assert command(client, M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED


def _status(vehicle) -> dict:
    """The live status, as published on Zenoh (sitl's status key), read from a second Zenoh peer."""
    got = []
    session = open_session(ZenohFlags(listen=(), connect=(vehicle.zenoh_endpoint,)))
    try:
        sub = session.declare_subscriber(VehicleKeys().sitl_status,
                                         lambda sample: got.append(sample.payload.to_bytes()))
        t_end = time.monotonic() + 5
        while not got and time.monotonic() < t_end:
            time.sleep(0.05)
        sub.undeclare()
    finally:
        session.close()
    assert got, "no status on Zenoh"
    return json.loads(got[-1])


def _lockstep_armed(*sitl_argv, params=(), streams=("ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE_TARGET")):
    """sitl in lockstep (tools.flights.lockstep: its own code, a client over a socketpair, simulated time), the
    parameters set, the streams asked for at 50 Hz, in GUIDED_NOGPS and armed, as a client does it."""
    v = LockstepSitl(("--warmup", "0.5", "--scenario", "nominal", *sitl_argv))
    m = v.client()
    for name, value in params:
        m.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
        echo = [x for x in v.stream(m, 0.1) if x.get_type() == "PARAM_VALUE" and x.param_id == name]
        assert echo and echo[-1].param_value == value
    v.arm_guided(m, {name: 50.0 for name in streams})
    return v, m


def _latest(msgs, kind):
    return [x for x in msgs if x.get_type() == kind][-1]


def test_guided_targets_rejected_as_arducopter_does_level_the_vehicle():
    v, m = _lockstep_armed()
    q10 = [float(x) for x in frames.quat_from_euler(math.radians(10), 0, 0)]
    scale = attitude_target.ClimbScale(2.5, 1.5)
    sent = {"invalid": 0}

    def stream(seconds, mask, q, thrust):
        def send(mav):
            mav.set_attitude_target_send(0, 1, 1, mask, q, 0.0, 0.0, 0.0, thrust)
            sent["invalid"] += mask != 7 or abs(sum(x * x for x in q) - 1.0) > 1e-3
        return _latest(v.stream(m, seconds, send), "ATTITUDE")

    stream(3.0, 7, q10, 0.62)           # lift off, tilted
    assert stream(1.0, 7, q10, 0.5).roll == pytest.approx(math.radians(10), abs=math.radians(1))
    for mask, q, why in ((7 | attitude_target.THROTTLE_IGNORE, q10, "THROTTLE_IGNORE"),
                         (1, q10, "partial rate ignore"),
                         (7, [x * 1.01 for x in q10], "quaternion norm")):
        stream(1.0, 7, q10, 0.5)
        att = stream(1.0, mask, q, 0.5)
        assert abs(att.roll) < math.radians(1), why
    # The outer loop's encoding: integrated yaw in the quaternion, its rate as feed-forward.
    # The embedded controller then flies exactly psidot_d = psidot_max * u.
    yaw_rate = 1.19 * 0.3
    yaw = [-_latest(v.stream(m, 0.02), "ATTITUDE").yaw]    # NED yaw -> W

    def turn(mav):
        yaw[0] += yaw_rate * 0.01
        tgt = attitude_target.encode(0.0, 0.0, yaw[0], yaw_rate, 0.0, scale)
        mav.set_attitude_target_send(0, 1, 1, tgt.type_mask, list(tgt.q), *tgt.body_rates_frd, tgt.thrust)
    at = _latest(v.stream(m, 2.0, turn, period_s=0.01), "ATTITUDE_TARGET")
    assert -at.body_yaw_rate == pytest.approx(yaw_rate, rel=0.02)   # FRD z is down
    # Every invalid target sent was counted.
    assert sent["invalid"] > 100 and v.sitl.server.rejected["attitude_target_invalid"] == sent["invalid"]


def test_direct_thrust_and_torque_only_when_enabled():
    weight = 1.79 * 9.81
    scale = actuator_target.DirectScale(48.0, (2.4, 2.4, 0.8))
    for enabled in (False, True):
        v, m = _lockstep_armed(*(("--direct",) if enabled else ()), params=[("GUID_TIMEOUT", 0.5)])
        lift = actuator_target.encode(1.15 * weight, (0.0, 0.0, 0.0), scale)
        z = _latest(v.stream(m, 1.5, lambda mav, lift=lift: mav.set_actuator_control_target_send(0, 0, 1, 1, lift)),
                    "LOCAL_POSITION_NED").z
        if not enabled:
            assert z == pytest.approx(0.0, abs=1e-6)   # ignored: still on the ground
            continue
        assert z < -0.1   # lifted off on thrust alone
        roll = actuator_target.encode(weight, (0.02, 0.0, 0.0), scale)
        att = _latest(v.stream(m, 0.2, lambda mav, roll=roll: mav.set_actuator_control_target_send(0, 0, 1, 1, roll)), "ATTITUDE")
        assert att.rollspeed > 0.05    # a positive roll torque rolls right (FLU x = FRD x)
        att = _latest(v.stream(m, 2.0), "ATTITUDE")   # GUID_TIMEOUT 0.5 s: back to the embedded controller, levelled
        assert abs(att.roll) < math.radians(2) and abs(att.pitch) < math.radians(2)


def test_every_streamable_message_is_served_and_sane(client):
    for name in ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE", "VFR_HUD", "SYSTEM_TIME",
                 "ATTITUDE_TARGET", "GPS_GLOBAL_ORIGIN"):
        client.mav.command_long_send(client.target_system, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                     getattr(M, f"MAVLINK_MSG_ID_{name}"), 0, 0, 0, 0, 0, 0)
        msg = recv(client, name)
        assert msg is not None, name
        if name == "ATTITUDE_QUATERNION":
            assert math.isclose(math.sqrt(msg.q1 ** 2 + msg.q2 ** 2 + msg.q3 ** 2 + msg.q4 ** 2), 1.0, rel_tol=1e-6)
        if name == "EXTENDED_SYS_STATE":
            assert msg.landed_state in (M.MAV_LANDED_STATE_ON_GROUND, M.MAV_LANDED_STATE_IN_AIR)
        if name == "SYSTEM_TIME":
            assert abs(msg.time_unix_usec / 1e6 - time.time()) < 5


def test_every_link_gets_telemetry_and_may_command(tmp_path):
    from tests.sitl_harness import free_port
    udp = free_port()
    with sitl(tmp_path, "--mavlink", f"udpin:127.0.0.1:{udp}") as v:
        tcp_client = v.connect()
        udp_client = mavutil.mavlink_connection(f"udpout:127.0.0.1:{udp}", source_system=254)
        t_end = time.monotonic() + 5
        hb = None
        while hb is None and time.monotonic() < t_end:
            udp_client.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = udp_client.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        assert hb is not None and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        udp_client.target_system = 1
        set_mode(udp_client, "GUIDED_NOGPS")
        assert recv(tcp_client, "HEARTBEAT", 3, cond=lambda h: h.custom_mode == 20) is not None
        udp_client.close()


def test_speed_factor_runs_simulated_time_faster_than_the_wall(tmp_path):
    t0 = time.monotonic()
    with sitl(tmp_path, "--speed", "4", "--duration", "12", "--report", str(tmp_path / "r.json")) as v:
        assert v.proc.wait(30) == 0
    wall = time.monotonic() - t0
    rep = report(tmp_path / "r.json")
    assert rep["t_sim_s"] == pytest.approx(12.0) and rep["clock"]["speed"] == 4.0
    assert wall < 12.0   # 12 s simulated took less than 12 s of wall: the factor is applied


def test_guid_options_bit_3_makes_thrust_collective_thrust():
    v, m = _lockstep_armed(params=[("GUID_OPTIONS", 8)], streams=("LOCAL_POSITION_NED",))

    def stream(seconds, thrust):
        send = lambda mav: mav.set_attitude_target_send(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, thrust)  # noqa: E731
        return _latest(v.stream(m, seconds, send), "LOCAL_POSITION_NED")
    weight_fraction = 1.79 * 9.81 / 48.0        # 0.366 of the four rotors' 48 N
    # As a climb rate 0.3 would descend; as thrust below the weight it stays on the floor.
    assert stream(1.5, weight_fraction - 0.06).z == 0.0
    # 0.5 would hold altitude as a climb rate; as thrust above the weight it climbs.
    assert stream(1.5, weight_fraction + 0.06).vz < -0.3


# Last: it stops the module's vehicle.
def test_shutdown_reports_timing_and_the_tlog_holds_both_directions(vehicle):
    m = vehicle.connect()
    m.mav.set_attitude_target_send(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5)   # in STABILIZE: logged, ignored
    assert command(m, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 100000) is not None
    vehicle.proc.send_signal(signal.SIGTERM)
    st = recv(m, "STATUSTEXT", 10, cond=lambda s: s.text.startswith("SITL stop"))
    assert st is not None and "p99" in st.text
    assert vehicle.proc.wait(10) == 0
    out = vehicle.output()
    assert "stopped (SIGTERM)" in out and "lateness p50" in out
    rep = report(vehicle.tmp / "report.json")
    assert rep["timing"]["samples"] == pytest.approx(rep["t_sim_s"] / 0.002, abs=1)   # one per step
    assert rep["timing"]["lateness_us"]["p99"] > 0
    assert rep["mavlink"]["rejected"]["position_target_not_flown"] == 5   # the take-off test's, every one counted
    log = mavutil.mavlink_connection(str(vehicle.tmp / "run.tlog"))
    kinds = set()
    while (msg := log.recv_match()) is not None:
        kinds.add((msg.get_type(), msg.get_srcSystem()))
    assert ("HEARTBEAT", 1) in kinds and ("COMMAND_LONG", 255) in kinds and ("SET_ATTITUDE_TARGET", 255) in kinds
