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
from tools.flights.lockstep import LockstepFlight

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
