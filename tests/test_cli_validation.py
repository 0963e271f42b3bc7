"""Every flag of every program is checked before anything connects (issue 12, defect 8): a clear message and
exit 2, never a traceback; and after arming, anything unexpected levels the vehicle and lands it."""
from __future__ import annotations

import numpy as np
import pytest

from bridge import mavlink_impairment_proxy, mocap_bridge, telemetry_bridge, vision_forwarder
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
                 ["--vehicle", "tcp:127.0.0.1"], ["--link-timeout-s", "inf"], ["--plan-start-pose", "0,0,0,0"],
                 ["--seed", "-1"], ["--zenoh-connect", "127.0.0.1:7447"]],
    mocap_bridge.main: [["--rigid-body", "b", "--natnet", "127.0.0.1"], ["--rigid-body", "b", "--stale-s", "nan"],
                        ["--rigid-body", "b", "--local-ip", "not-an-ip"], ["--rigid-body", "b", "--source-id", "-3"]],
    vision_forwarder.main: [["--rate-hz", "1"], ["--rate-hz", "nan"], ["--source-system", "0"],
                            ["--pose-key", "a/**"]],
    telemetry_bridge.main: [["--rate-hz", "0"], ["--source-system", "256"], ["--vehicle", "bogus"]],
    mavlink_impairment_proxy.main: [["--impairment", "poor_wifi", "--listen", "127.0.0.1:0"],
                                    ["--impairment", "poor_wifi", "--vehicle", "nohost"]],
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


class _RecordingCommander:
    refused_frames = 0

    def __init__(self):
        self.sent = []

    def send_attitude_target(self, t):
        self.sent.append(("attitude", t.thrust, tuple(t.q)))

    def land(self):
        self.sent.append(("land",))

    def close(self):
        self.sent.append(("close",))


def test_an_exception_after_arming_levels_and_lands_the_vehicle_then_exits_8(monkeypatch, tmp_path):
    from bridge.attitude_target import ClimbScale
    from bridge.command_encoding import CommandScale, NormalizedEncoder

    rec = _RecordingCommander()

    def fake_init(self, args):
        self.args, self.commander, self.armed_by_us = args, rec, False
        self.encoder = NormalizedEncoder(CommandScale(1.6, 1.6, 7.7, 1.19), ClimbScale(2.5, 1.5), 0.6)
        self.final, self.sent, self.failsafe_events = {}, 0, {}
        self.poses = type("P", (), {"counters": lambda s: {}, "transport_ms": []})()
        self.estimator = type("E", (), {"refusals": {}})()
        self.in_out_us = []

    def fake_prepare(self):
        self.armed_by_us = True

    def fake_fly(self):
        raise RuntimeError("a bug met in flight")
    monkeypatch.setattr(outer.OuterLoop, "__init__", fake_init)
    monkeypatch.setattr(outer.OuterLoop, "prepare", fake_prepare)
    monkeypatch.setattr(outer.OuterLoop, "fly", fake_fly)
    monkeypatch.setattr(outer.OuterLoop, "close", lambda self: self.commander.close())
    code = outer.main(["--report", str(tmp_path / "r.json")])
    assert code == 8
    kinds = [s[0] for s in rec.sent]
    assert kinds[:2] == ["attitude", "land"] and kinds[-1] == "close"   # level, LAND, then the link closes
    level = rec.sent[0]
    assert level[1] == pytest.approx(0.5) and np.allclose(np.abs(level[2]), (1, 0, 0, 0), atol=1e-9)


def test_an_exception_before_arming_only_refuses(monkeypatch):
    rec = _RecordingCommander()

    def fake_init(self, args):
        self.args, self.commander, self.armed_by_us = args, rec, False
        self.final, self.sent, self.failsafe_events = {}, 0, {}

    monkeypatch.setattr(outer.OuterLoop, "__init__", fake_init)
    monkeypatch.setattr(outer.OuterLoop, "prepare", lambda self: (_ for _ in ()).throw(RuntimeError("x")))
    monkeypatch.setattr(outer.OuterLoop, "close", lambda self: self.commander.close())
    assert outer.main([]) == 2
    assert [s[0] for s in rec.sent] == ["close"]
