"""MAVLink 2 signing (issue 12, defect 9): with a key, only frames signed with it are acted on."""
from __future__ import annotations

import hashlib
import json
import os

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from bridge import mavlink_signing
from bridge.config import ConfigError
from bridge.identities import SYSTEM_IDS
from bridge.mavlink_endpoint import Peer, _new_parser, _parse
from tools.flights.lockstep import LockstepFlight, LockstepSitl

KEY = hashlib.sha256(b"lab passphrase").digest()


def _packer(sysid=255, key=None, link_id=1, timestamp=None):
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=190)
    if key is not None:
        mavlink_signing.sign(mav, key, link_id)
        if timestamp is not None:
            mav.signing.timestamp = timestamp
    return mav


def _frame(mav, msg) -> bytes:
    buf = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return buf


def _vehicle_peer():
    return Peer("test", _new_parser(1, 1, KEY))


def _heartbeat():
    return M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)


def test_signed_frames_pass_unsigned_badly_signed_and_replayed_are_refused_and_counted():
    peer, got = _vehicle_peer(), []
    good = _packer(key=KEY)
    f1 = _frame(good, _heartbeat())
    for data in (f1, f1, _frame(_packer(), _heartbeat()), _frame(_packer(key=b"x" * 32), _heartbeat()),
                 _frame(good, _heartbeat())):
        _parse(peer, data, lambda p, m: got.append(m.get_type()))
    assert got == ["HEARTBEAT", "HEARTBEAT"]          # the first and the last; the replay of f1 refused
    assert peer.counters.bad_signature == 3


def test_radio_status_is_accepted_unsigned_as_ardupilot_accepts_it():
    peer, got = _vehicle_peer(), []
    _parse(peer, _frame(_packer(), M.MAVLink_radio_status_message(200, 190, 100, 90, 80, 0, 0)),
           lambda p, m: got.append(m.get_type()))
    assert got == ["RADIO_STATUS"] and peer.counters.bad_signature == 0


def test_a_forged_frame_stamped_far_ahead_does_not_lock_the_genuine_stream_out():
    """pymavlink records a stream's timestamp before comparing the signature; ours compares first."""
    peer, got = _vehicle_peer(), []
    good = _packer(key=KEY)
    forger = _packer(key=b"y" * 32, timestamp=good.signing.timestamp + 10**12)
    for data in (_frame(forger, _heartbeat()), _frame(good, _heartbeat()), _frame(good, _heartbeat())):
        _parse(peer, data, lambda p, m: got.append(m.get_type()))
    assert got == ["HEARTBEAT", "HEARTBEAT"]


def test_the_key_file_is_hex_or_a_passphrase_and_must_be_private(tmp_path):
    hexfile, phrase = tmp_path / "k.hex", tmp_path / "k.txt"
    hexfile.write_text(KEY.hex() + "\n")
    phrase.write_text("lab passphrase\n")
    for f in (hexfile, phrase):
        os.chmod(f, 0o600)
        assert mavlink_signing.load_key(f) == KEY
    os.chmod(phrase, 0o644)
    with pytest.raises(ConfigError, match="readable by others"):
        mavlink_signing.load_key(phrase)
    with pytest.raises(ConfigError, match="not found"):
        mavlink_signing.load_key(tmp_path / "none")


def test_a_signed_sitl_ignores_an_unsigned_client_and_the_signed_outer_loop_flies(tmp_path):
    """Both programs with the key, in lockstep (tools.flights.lockstep: the same frames over a socketpair): the
    signed outer loop flies; an unsigned client's commands, its own identity's included, are neither acted
    on nor answered."""
    key_file = tmp_path / "key"
    key_file.write_text("lab passphrase")
    os.chmod(key_file, 0o600)
    log, out = tmp_path / "o.qblog", tmp_path / "o.json"
    flight = LockstepFlight(("--warmup", "0.5", "--signing-key", str(key_file)),
                            ("--scheme", "ecpd", "--trajectory", "hover", "--duration", "2", "--settle", "0.5",
                             "--log", str(log), "--report", str(out), "--signing-key", str(key_file)))
    intruder = flight.client(source_system=255, source_component=191)
    arm = (1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0)
    intruder.mav.command_long_send(*arm)
    flight.advance(2.0)
    acks = [m for m in flight.received(intruder) if m.get_type() == "COMMAND_ACK"]
    assert acks == [] and not flight.sitl.sim.autopilot.armed
    r = flight.fly()
    # the outer loop's own identity, unsigned: refused too
    mimic = flight.client(source_system=SYSTEM_IDS["outer-loop"], source_component=M.MAV_COMP_ID_ONBOARD_COMPUTER)
    mimic.mav.command_long_send(*arm)
    flight.advance(0.5)
    assert [m for m in flight.received(mimic) if m.get_type() == "COMMAND_ACK"] == []
    rep = flight.stop_sitl()
    assert r["returncode"] == 0, r["stderr"]
    assert json.loads(out.read_text())["refused_frames"] == 0
    assert rep["signing"] and rep["links"]["bad_signature"] >= 2
    assert rep["autopilot"]["setpoints"] > 500 and not rep["armed"]


# -- replays (issue 27): one table for the vehicle, across connections and restarts ---------------------------

def _recorded(n=5):
    """n signed frames of one client's stream, as an attacker records them off the wire."""
    mav = _packer(sysid=SYSTEM_IDS["outer-loop"], key=KEY)
    return [_frame(mav, M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
            for _ in range(n)]


def _peers_sharing(streams, n=2):
    return [Peer(f"conn{k}", _new_parser(1, 1, KEY, streams)) for k in range(n)]


def test_a_replay_on_a_fresh_connection_is_refused_by_the_vehicles_one_table():
    """The frames of a session, recorded and sent again on a new connection (the landed vehicle armed and climbed
    on a5dd7e6): the table is the vehicle's, not the connection's."""
    frames = _recorded()
    streams = mavlink_signing.SigningStreams()
    first, fresh = _peers_sharing(streams)
    got = []
    for f in frames:
        _parse(first, f, lambda p, m: got.append("first"))
    for f in frames:
        _parse(fresh, f, lambda p, m: got.append("replay"))
    assert got == ["first"] * 5 and fresh.counters.bad_signature == 5 and streams.refused["replay"] == 5


def test_a_connection_opened_long_ago_refuses_a_stream_that_starts_a_minute_in_the_past():
    """The age limit counts from the vehicle's clock now, not from when the connection opened (75 s-old frames
    were accepted on an idle connection opened before the flight)."""
    old = _packer(sysid=SYSTEM_IDS["outer-loop"], key=KEY,
                  timestamp=mavlink_signing.now_timestamp() - 75 * 100_000)
    streams = mavlink_signing.SigningStreams()
    (peer,) = _peers_sharing(streams, 1)
    peer.mav.signing.timestamp -= 80 * 100_000   # the connection's own clock: opened 80 s ago
    got = []
    _parse(peer, _frame(old, _heartbeat()), lambda p, m: got.append(m))
    assert got == [] and streams.refused["too_old"] == 1


def test_the_table_survives_a_restart_and_a_stream_never_seen_must_start_after_it(tmp_path):
    state = tmp_path / "key.streams.json"
    frames = _recorded(6)
    streams = mavlink_signing.SigningStreams(state)
    (peer,) = _peers_sharing(streams, 1)
    for f in frames:
        _parse(peer, f, lambda p, m: None)
    streams.save_if_due(0.0)
    assert oct(state.stat().st_mode & 0o777) == "0o600"
    # A restart: every recorded frame is refused; a genuine new session is not.
    again = mavlink_signing.SigningStreams(state)
    (peer2,) = _peers_sharing(again, 1)
    got = []
    for f in frames:
        _parse(peer2, f, lambda p, m: got.append(m))
    assert got == [] and again.refused["replay"] == 6
    new_session = _packer(sysid=SYSTEM_IDS["outer-loop"], key=KEY, link_id=1)
    _parse(peer2, _frame(new_session, _heartbeat()), lambda p, m: got.append(m))
    assert len(got) == 1
    # A stranger's stream recorded before the restart, never seen by the vehicle, stamped before its newest
    stranger = _packer(sysid=99, key=KEY, timestamp=again.restored_newest - 10)
    _parse(peer2, _frame(stranger, _heartbeat()), lambda p, m: got.append(m))
    assert len(got) == 1 and again.refused["before_restart"] >= 1


def test_a_state_file_that_cannot_be_read_is_a_refusal_and_one_that_cannot_be_written_is_counted(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="signing state cannot be read"):
        mavlink_signing.SigningStreams(bad)
    full = mavlink_signing.SigningStreams(tmp_path / "no-such-dir" / "state.json")
    (peer,) = _peers_sharing(full, 1)
    _parse(peer, _recorded(1)[0], lambda p, m: None)
    with pytest.raises(OSError):
        full.save_if_due(0.0)
    assert full.save_errors == 1


def test_a_recorded_session_replayed_to_a_restarted_sitl_does_not_arm_it(tmp_path):
    """The outer loop's own set-up frames (mode, arm), recorded on the link to a signed sitl and sent again
    after sitl restarted: refused (bad signatures counted), the vehicle stays disarmed."""
    key_file = tmp_path / "key"
    key_file.write_text(KEY.hex())
    os.chmod(key_file, 0o600)
    recorded = []
    mav = _packer(sysid=SYSTEM_IDS["outer-loop"], key=KEY)
    for msg in (M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 20, 0, 0, 0, 0, 0),
                M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)):
        recorded.append(_frame(mav, msg))
    def boot_and_send(frames):
        vehicle = LockstepSitl(("--warmup", "0.1", "--signing-key", str(key_file)))
        link = vehicle.client(source_system=SYSTEM_IDS["outer-loop"])
        vehicle.advance(0.5)
        for f in frames:
            vehicle.feed(link, f)
        vehicle.advance(0.2)
        return vehicle

    first = boot_and_send(recorded)
    assert first.sitl.sim.autopilot.armed          # the genuine session armed it
    first.stop_sitl()
    again = boot_and_send(recorded)                # sitl restarted, the same frames replayed
    status = again.stop_sitl()
    assert not again.sitl.sim.autopilot.armed
    assert status["links"]["bad_signature"] == 2 and status["signing_refused"]["replay"] == 2
