"""The lab's Zenoh, locked down (issue 12, defect 9): TLS to one router, a login per program, and access control
that lets only the named programs put on the keys that fly a vehicle. Real router, real sitl, loopback only."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from bridge import pose_codec
from bridge.keys import VehicleKeys
from bridge.lab.zenoh_lab import write_lab
from bridge.zenoh_session import ZenohFlags, ZenohSetupError, open_session
from tests.sitl_harness import ROOT, free_port, sitl

KEYS = VehicleKeys()


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    out = tmp_path_factory.mktemp("lab") / "zenoh"
    configs = write_lab(out, ("127.0.0.1", free_port()))
    router = subprocess.Popen([sys.executable, "-m", "bridge.lab.zenoh_router", "--config", str(out / "router.json5")],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert router.stdout.readline().startswith("zenoh-router: routing"), router.stderr.read()
        yield out, configs
    finally:
        router.terminate()
        router.wait(10)


def _session(path):
    return open_session(ZenohFlags(config_file=str(path)))


def _impostor(source_id: int) -> bytes:
    return pose_codec.encode(pose_codec.Pose(1, time.time(), np.array([0.3, 0.0, 1.0]), np.array([1.0, 0, 0, 0]),
                                             source_id=source_id))


def test_only_the_named_programs_put_on_the_pose_and_command_keys(lab, tmp_path):
    out, configs = lab
    reader = _session(configs["outer-loop"])
    poses, commands = [], []
    subs = [reader.declare_subscriber(KEYS.mocap_pose, lambda s: poses.append(pose_codec.decode(
                bytes(s.payload.to_bytes())).source_id)),
            reader.declare_subscriber(f"{KEYS.root}/command/mavlink", lambda s: commands.append(1))]
    sessions = {p: _session(configs[p]) for p in ("viewer", "telemetry-bridge", "vision-forwarder", "operator")}
    try:
        # sitl itself, through the router with its login (no listening of its own)
        with sitl(tmp_path, "--zenoh-config", str(configs["sitl"]), "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"):
            time.sleep(2.0)
            for k, name in enumerate(("viewer", "telemetry-bridge", "vision-forwarder", "operator")):
                sessions[name].put(KEYS.mocap_pose, _impostor(50 + k))
            sessions["operator"].put(f"{KEYS.root}/command/mavlink", b"frame")
            sessions["viewer"].put(f"{KEYS.root}/command/mavlink", b"frame")
            time.sleep(0.5)
    finally:
        for s in subs:
            s.undeclare()
        reader.close()
        for s in sessions.values():
            s.close()
    assert len(poses) > 20 and set(poses) == {0}, set(poses)   # sitl's (source 0) only: every impostor dropped
    assert len(commands) == 1                                  # the operator's, not the viewer's


def test_no_login_a_wrong_password_or_an_untrusted_router_cannot_connect(lab, tmp_path):
    out, configs = lab
    cfg = json.loads(configs["viewer"].read_text())
    variants = {"no_login": lambda c: c["transport"].pop("auth"),
                "wrong_password": lambda c: c["transport"]["auth"]["usrpwd"].update(password="guess"),
                "no_ca": lambda c: c["transport"].pop("link")}
    for name, change in variants.items():
        c = json.loads(json.dumps(cfg))
        change(c)
        path = tmp_path / f"{name}.json5"
        path.write_text(json.dumps(c))
        with pytest.raises(ZenohSetupError):
            open_session(ZenohFlags(config_file=str(path)))


def test_every_lab_file_is_private_and_the_router_listens_on_tls_only(lab):
    out, _ = lab
    assert (out.stat().st_mode & 0o777) == 0o700
    assert all((f.stat().st_mode & 0o077) == 0 for f in out.iterdir())
    router = json.loads((out / "router.json5").read_text())
    assert all(e.startswith("tls/") for e in router["listen"]["endpoints"])
    assert router["access_control"]["default_permission"] == "deny"
