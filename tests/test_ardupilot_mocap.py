"""ardupilot-mocap: ArduPilot SITL's FDM packets become camera-like poses on Zenoh, in W, checked field by field."""
from __future__ import annotations

import math
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from bridge import frames, pose_codec
from bridge.keys import VehicleKeys
from bridge.zenoh_session import ZenohFlags, open_session
from tools.flights.ardupilot_mocap import FDM_VERSION, FdmError, parse_fdm, state_of_fdm
from tools.flights.sim_mocap import StepClock, StepLine
from tests.sitl_harness import ROOT
from tools.flights.live_experiment import free_port

ORIGIN = frames.LAB_ORIGIN


def fdm_packet(north: float, east: float, up: float, roll=0.0, pitch=0.0, yaw=0.0, version=FDM_VERSION) -> bytes:
    """A FlightGear net-FDM packet as ArduPilot's SITL writes it (network order), padded to its full size."""
    lat, lon, alt = frames.ned_to_geodetic(*ORIGIN, np.array([north, east, -up]))
    head = struct.pack(">II3d4f", version, 0, math.radians(lon), math.radians(lat), alt, up, roll, pitch, yaw)
    return head + bytes(408 - len(head))


def test_a_packet_becomes_the_lab_frame_pose():
    x = state_of_fdm(parse_fdm(fdm_packet(1.0, 2.0, 0.5, roll=0.1, pitch=0.2, yaw=1.0)), ORIGIN)
    assert x[0:3] == pytest.approx([1.0, -2.0, 0.5], abs=1e-6)       # W: north, west, up
    phi, theta, psi = frames.euler_from_quat(x[6:10])
    assert (phi, theta, psi) == pytest.approx((0.1, -0.2, -1.0), abs=1e-6)   # FRD in NED -> FLU in W


@pytest.mark.parametrize("packet, reason", [
    (b"\x00" * 20, "size"),
    (fdm_packet(0, 0, 0, version=7), "version"),
    (fdm_packet(0, 0, 0, roll=float("nan")), "non_finite"),
    (fdm_packet(0, 0, 0, roll=5.0), "attitude_range"),
])
def test_a_bad_packet_is_refused_by_reason(packet, reason):
    with pytest.raises(FdmError) as e:
        parse_fdm(packet)
    assert e.value.reason == reason


def test_a_packet_far_from_the_origin_is_refused():
    with pytest.raises(FdmError) as e:
        state_of_fdm(parse_fdm(fdm_packet(2e4, 0, 0)), ORIGIN)
    assert e.value.reason == "far_from_origin"


def test_the_step_clock_takes_the_bursts_out_and_is_never_ahead_of_arrival():
    rng = np.random.default_rng(1)
    period = 1.0 / 1200
    true = np.arange(6000) * period
    # bursts: each step arrives at the end of its 5 ms block, plus a little noise
    arrival = 100.0 + (np.floor(true / 0.005) + 1) * 0.005 + rng.uniform(0, 2e-4, len(true))
    clock = StepClock()
    stamps = np.array([clock.stamp(a) for a in arrival])
    assert np.all(stamps <= arrival)
    late = arrival - 100.0 - true
    err = stamps[1200:] - 100.0 - true[1200:]
    assert np.ptp(err) < 0.2 * np.ptp(late[1200:])       # the jitter is mostly gone (a constant offset stays)


def quantized(x: np.ndarray, grid_m: float = 0.0111) -> np.ndarray:
    """Positions on ArduPilot's Location grid (1e-7 deg of latitude is 1.11 cm)."""
    return np.round(x / grid_m) * grid_m


def test_the_step_line_follows_uniform_motion_without_lag():
    line = StepLine()
    k = np.arange(400)
    truth = np.stack([0.3 + 0.8 * k / 1200, -0.2 * k / 1200, np.full(len(k), 1.0)], axis=1)
    out = np.array([line.update(p) for p in truth])
    assert np.allclose(out[StepLine.WINDOW:], truth[StepLine.WINDOW:], atol=1e-12)


def test_the_step_line_takes_most_of_the_location_grid_out_of_the_lemniscate():
    t = np.arange(0.0, 20.0, 1.0 / 1200)
    truth = np.stack([0.5 * np.sin(np.pi / 2 * t), np.cos(np.pi / 4 * t), 1.0 + 0.0 * t], axis=1)
    raw = quantized(truth)
    line = StepLine()
    out = np.array([line.update(p) for p in raw])
    n = StepLine.WINDOW
    raw_err = np.sqrt(np.mean((raw[n:, :2] - truth[n:, :2]) ** 2))
    line_err = np.sqrt(np.mean((out[n:, :2] - truth[n:, :2]) ** 2))
    assert raw_err > 0.0025                  # the grid's own 3 mm
    assert line_err < 0.5 * raw_err


def test_the_program_publishes_poses_from_fdm_packets(tmp_path):
    zen = f"tcp/127.0.0.1:{free_port()}"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        fdm_port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "tools.flights.ardupilot_mocap", "--fdm", f"127.0.0.1:{fdm_port}",
                             "--scenario", "nominal", "--rate-hz", "50", "--zenoh-listen", zen, "--duration", "20"],
                            cwd=ROOT, stdout=subprocess.PIPE, text=True)
    got, truth = [], []
    session = open_session(ZenohFlags(listen=(), connect=(zen,)))
    try:
        assert "ardupilot-mocap" in proc.stdout.readline()
        keys = VehicleKeys()
        subs = [session.declare_subscriber(keys.mocap_pose, lambda smp: got.append(bytes(smp.payload.to_bytes()))),
                session.declare_subscriber(keys.truth_pose, lambda smp: truth.append(bytes(smp.payload.to_bytes())))]
        # Send until both streams have delivered 20 (or 15 s pass): how soon they do on a busy machine, with the
        # subscriptions still propagating, is not this test's point.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            t_end = time.monotonic() + 15.0
            while time.monotonic() < t_end and min(len(got), len(truth)) < 20:
                tx.sendto(fdm_packet(0.3, -0.4, 1.2, yaw=0.5), ("127.0.0.1", fdm_port))
                tx.sendto(b"garbage", ("127.0.0.1", fdm_port))
                time.sleep(0.002)
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
        proc.terminate()
        proc.wait(10)
    poses = [pose_codec.decode(p) for p in got]
    # both streams flow
    assert len(poses) >= 20
    assert all(not p.is_truth and p.flags & pose_codec.FLAG_TRACKING_VALID for p in poses)
    assert np.allclose([p.position for p in poses], [0.3, 0.4, 1.2], atol=1e-6)   # nominal mocap: no noise
    assert frames.euler_from_quat(poses[-1].quaternion)[2] == pytest.approx(-0.5, abs=1e-6)
    assert all(pose_codec.decode(p).is_truth for p in truth) and len(truth) >= 20
