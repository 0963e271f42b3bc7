"""Every flag of every program is checked before anything connects (issue 12, defect 8): a clear message and
exit 2, never a traceback; and after arming, anything unexpected levels the vehicle and lands it."""
from __future__ import annotations

import numpy as np
import pytest

from bridge.lab import mavlink_impairment_proxy, mocap_bridge, telemetry_bridge, vision_forwarder
from bridge import frames
from outer_loop import main as outer
from sitl import main as sitl_main

BAD = {
    sitl_main.main: [["--speed", "1e9"], ["--speed", "0"], ["--duration", "nan"], ["--sysid", "300"],
                     ["--start", "nan,0,0,0"], ["--start", "1,2"], ["--instance", "-1"], ["--warmup", "nan"],
                     ["--truth-rate", "nan"], ["--mavlink", "tcpin:127.0.0.1:99999"], ["--mavlink", "junk"],
                     ["--zenoh-listen", "tcp/127.0.0.1"], ["--zenoh-config", "/nonexistent.json5"],
                     ["--origin", "91,0,0"], ["--report", "/nonexistent-dir/r.json"], ["--key-prefix", "a/*"]],
    outer.main: [["--rate", "nan"], ["--rate", "0"], ["--rate", "-500"], ["--duration", "nan"],
                 ["--stale-pose-s", "nan"], ["--lost-pose-s", "-1"], ["--stale-pose-s", "2", "--lost-pose-s", "1"],
                 ["--pose-key", "qball/**"], ["--pose-key", "qball/*/mocap/pose"], ["--log", "/nonexistent-dir/x.qblog"],
                 ["--mavlink", "tcp:127.0.0.1"], ["--link-timeout-s", "inf"], ["--plan-start-pose", "0,0,0,0"],
                 ["--seed", "-1"], ["--zenoh-connect", "127.0.0.1:7447"]],
    mocap_bridge.main: [["--rigid-body", "b", "--natnet", "127.0.0.1"], ["--rigid-body", "b", "--stale-s", "nan"],
                        ["--rigid-body", "b", "--local-ip", "not-an-ip"], ["--rigid-body", "b", "--source-id", "-3"]],
    vision_forwarder.main: [["--rate-hz", "1"], ["--rate-hz", "nan"], ["--source-system", "0"],
                            ["--pose-key", "a/**"]],
    telemetry_bridge.main: [["--rate-hz", "0"], ["--source-system", "256"], ["--mavlink", "bogus"]],
    mavlink_impairment_proxy.main: [["--impairment", "poor_wifi", "--listen", "127.0.0.1:0"],
                                    ["--impairment", "poor_wifi", "--mavlink", "nohost"]],
}
CASES = [(fn, argv) for fn, cases in BAD.items() for argv in cases]


@pytest.mark.parametrize("fn, argv", CASES, ids=[f"{fn.__module__}:{' '.join(a)}" for fn, a in CASES])
def test_a_bad_flag_is_refused_with_a_message_before_anything_connects(fn, argv, capsys):
    with pytest.raises(SystemExit) as e:
        fn(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2
    assert "error: argument" in err or "error:" in err, err
    assert "Traceback" not in err


@pytest.mark.parametrize("content", [b"\xff\xfe\x00garbage", b"[plant\nmass_scale = ", b""])
def test_a_garbled_scenario_or_vehicle_file_is_a_message_not_a_traceback(tmp_path, content, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(content)
    for flag in ("--scenario", "--vehicle"):
        assert sitl_main.main([flag, str(bad)]) == 2
        err = capsys.readouterr().err
        assert str(bad) in err and "Traceback" not in err, err


def test_a_zenoh_port_in_use_is_a_message(tmp_path, capsys):
    import socket

    from tests.sitl_harness import free_port
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen(1)
    port = taken.getsockname()[1]
    try:
        code = sitl_main.main(["--mavlink", f"tcpin:127.0.0.1:{free_port()}",
                               "--zenoh-listen", f"tcp/127.0.0.1:{port}", "--scenario", "nominal"])
    finally:
        taken.close()
    err = capsys.readouterr().err
    assert code == 2 and "Zenoh" in err and "Traceback" not in err, err


def test_an_exception_after_arming_levels_and_lands_the_vehicle_then_exits_8(monkeypatch, tmp_path):
    """A bug met in flight (the law raising, 2 s into the trajectory), flown in lockstep against sitl: the
    outer loop sends the level setpoint and LAND, exits 8, and the vehicle lands and disarms itself."""
    from pymavlink import mavutil

    import outer_loop.main
    from tools.flights.lockstep import LockstepFlight

    real_entry_point = outer_loop.main.entry_point
    calls = [0]

    def entry_point(kernel, args):   # the loop's cycle (outer_loop.cycle_step), failing 2 s into the trajectory
        step = real_entry_point(kernel, args)

        def failing(*a):
            calls[0] += 1
            if calls[0] > 5000:   # about 2 s of the trajectory at 500 Hz, after the take-off's and settle's
                raise RuntimeError("a bug met in flight")
            return step(*a)
        return failing
    monkeypatch.setattr(outer_loop.main, "entry_point", entry_point)
    tlog = tmp_path / "sitl.tlog"
    flight = LockstepFlight(("--warmup", "0.5", "--tlog", str(tlog)),
                            ("--scheme", "ecpd", "--trajectory", "hover", "--settle", "0.5", "--duration", "20",
                             "--log", str(tmp_path / "o.qblog"), "--report", str(tmp_path / "r.json")))
    r = flight.fly()
    assert r["returncode"] == 8 and "FAILED after arming (RuntimeError: a bug met in flight)" in r["stderr"]
    assert flight.sitl.sim.autopilot.mode_name == "LAND"
    flight.advance(20.0)
    assert flight.sitl.sim.vehicle.landed and not flight.sitl.sim.autopilot.armed
    flight.stop_sitl()
    # on the wire: after the last law setpoint, the level one (thrust 0.5: hold the height; no tilt), then LAND
    m = mavutil.mavlink_connection(str(tlog))
    ours = []
    while (msg := m.recv_match()) is not None:
        if msg.get_srcSystem() == 245 and msg.get_type() in ("SET_ATTITUDE_TARGET", "COMMAND_LONG"):
            ours.append(msg)
    land = next(i for i, msg in enumerate(ours) if msg.get_type() == "COMMAND_LONG"
                and msg.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE and msg.param2 == 9)
    level = ours[land - 1]
    assert level.get_type() == "SET_ATTITUDE_TARGET" and level.thrust == pytest.approx(0.5)
    roll, pitch, _ = frames.euler_from_quat(np.array(level.q))
    assert abs(roll) < 1e-6 and abs(pitch) < 1e-6


def test_an_exception_before_arming_only_refuses(monkeypatch, tmp_path):
    """The same bug before arming (while the command encoding is built): exit 2, nothing sent to fly."""
    from tools.flights.lockstep import LockstepFlight

    monkeypatch.setattr(outer.OuterLoop, "_build_encoding", lambda self, direct: (_ for _ in ()).throw(RuntimeError("x")))
    flight = LockstepFlight((), ("--scheme", "ecpd", "--log", str(tmp_path / "o.qblog")))
    r = flight.fly()
    ap = flight.sitl.sim.autopilot
    assert r["returncode"] == 2 and "failed before arming: RuntimeError: x" in r["stderr"]
    assert not ap.armed and ap.mode_name == "STABILIZE" and ap.counters["setpoints"] == 0
