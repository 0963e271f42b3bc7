"""A pose stream that cannot be walked (issue 27): a stranger publishing under the genuine stream's source id.

On a5dd7e6, copying the source id and the next sequence number and adding a slowly growing offset walked the
vehicle 1.9 m sideways in 20 s (failsafe none); poses recorded 5 s earlier and re-stamped made the estimator
refuse the genuine ones; a copy stamped 15 ms ahead locked genuine poses out. Each is refused here as a stream
(outer_loop.stream_guard): the pose goes stale, the vehicle levels and lands on the lost pose. In lockstep."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from bridge import pose_codec
from outer_loop.stream_guard import StreamGuard
from tools.flights.lockstep import LockstepFlight


def _spoofed_hover(tmp_path, forge=None, walk_m_s=None):
    """A hover; from the track phase on, a stranger on the same key, under the genuine source id. Either it
    answers every genuine pose at once with forge(pose, t_since, recorded) (a pose, or None), or (walk_m_s) it
    sends each next frame before the genuine one, as the slow spoof of issue 27 did: its number and its capture
    time, predicted from the stream, published 1 ms after that capture (the genuine one arrives with the
    camera's latency), the position moved sideways at walk_m_s. Returns (exit code, stderr, outer report, truth,
    when the spoof began)."""
    report = tmp_path / "outer.json"
    flight = LockstepFlight(("--warmup", "0.5"), ("--scheme", "ecpd", "--trajectory", "hover", "--duration", "20",
                                                  "--settle", "0.5", "--log", str(tmp_path / "outer.qblog"),
                                                  "--report", str(report)))
    session = flight.session()
    pub = session.declare_publisher(flight.keys.mocap_pose)
    began, recorded = [], []
    forged: set[bytes] = set()

    def put(fake) -> None:
        payload = pose_codec.encode(fake)
        forged.add(payload)
        pub.put(payload)

    def on_genuine(sample):
        data = bytes(sample.payload.to_bytes())
        if data in forged:    # our own, delivered back to us
            return
        pose = pose_codec.decode(data)
        recorded.append(pose)
        if not began and flight.phase() == "track":
            began.append(flight.t_sim)
        if began and forge is not None:
            fake = forge(pose, flight.t_sim - began[0], recorded)
            if fake is not None:
                put(fake)

    sent_ahead: set[int] = set()

    def send_the_next_frame_first():
        if not began or len(recorded) < 2:
            return True
        last, before = recorded[-1], recorded[-2]
        seq, capture = last.seq + 1, last.capture_time_s + (last.capture_time_s - before.capture_time_s)
        now = flight.clock.time()
        if seq not in sent_ahead and now >= capture + 0.001:
            sent_ahead.add(seq)
            put(dataclasses.replace(last, seq=seq, capture_time_s=capture, publish_time_ns=int(now * 1e9),
                                    position=last.position + np.array([0.0, walk_m_s * (flight.t_sim - began[0]),
                                                                       0.0])))
        return True

    session.declare_subscriber(flight.keys.mocap_pose, on_genuine)
    if walk_m_s is not None:
        flight.every(0.0005, send_the_next_frame_first)
    r = flight.fly()
    truth = np.array(sorted(flight.truth))
    return r["returncode"], r["stderr"], json.loads(report.read_text()), truth, began


def _interleaves(pose, t, recorded):
    """A copy of each frame, its number and stamps, moved 0.1 m/s sideways: twice the rate on one source."""
    return dataclasses.replace(pose, position=pose.position + np.array([0.0, 0.1 * t, 0.0]))


def _replays(pose, t, recorded):
    """The re-stamped replay: the frame of 5 s ago (150 frames at 30 Hz), stamped as this one."""
    if len(recorded) < 151:
        return None
    old = recorded[-151]
    return dataclasses.replace(old, capture_time_s=pose.capture_time_s, publish_time_ns=pose.publish_time_ns)


def _skews(pose, t, recorded):
    """The skewed copy: this frame, stamped 15 ms ahead (inside the 20 ms tolerance)."""
    return dataclasses.replace(pose, capture_time_s=pose.capture_time_s + 0.015)


@pytest.mark.parametrize("how", ["slow_spoof", "interleaved", "restamped_replay", "skewed_copy"])
def test_a_stranger_under_the_genuine_source_id_is_refused_as_a_stream_and_the_vehicle_lands(tmp_path, how):
    if how == "slow_spoof":
        code, err, rep, truth, began = _spoofed_hover(tmp_path, walk_m_s=0.1)
    else:
        forge = {"interleaved": _interleaves, "restamped_replay": _replays, "skewed_copy": _skews}[how]
        code, err, rep, truth, began = _spoofed_hover(tmp_path, forge)
    assert began, "the flight never reached its track phase"
    assert code == 0 and "REFUSING the pose stream of source id 0" in err, err
    assert rep["poses"]["stream_refused"] and rep["poses"]["rejected"]["stream_refused"] > 0
    assert rep["failsafe_events"].get("pose_lost") == 1 and "planned_land" not in rep["failsafe_events"]
    # never walked (1.9 m on a5dd7e6): what it drifts is the blind level-and-land after the refusal (8-15 cm)
    assert np.max(np.abs(truth[:, 1])) < 0.25 and np.max(np.abs(truth[:, 2])) < 0.25


def test_the_guard_drops_a_byte_identical_duplicate_and_refuses_a_conflict_for_good():
    g = StreamGuard(window=4)
    pose = (1.0, 2.0, 0.5, 1.0, 0.0, 0.0, 0.0)
    assert g.check(10, 100.0, pose) is None
    assert g.check(10, 100.0, pose) == "duplicate" and g.refused_why is None     # a lossy link's repeat
    assert g.check(12, 100.066, pose) is None and g.check(11, 100.033, pose) is None   # reordered, not refused
    assert g.check(11, 100.034, pose) == "stream_refused" and "came twice" in g.refused_why
    assert g.check(13, 100.1, pose) == "stream_refused"                          # for good


def test_the_guard_refuses_frames_far_behind_the_newest():
    g = StreamGuard(window=4)
    for seq in range(20, 30):
        assert g.check(seq, seq / 30, (0.0,) * 7) is None
    assert g.check(27, 27 / 30 + 1.0, (0.0,) * 7) == "stream_refused"    # remembered, another stamp
    g = StreamGuard(window=4)
    for seq in range(20, 30):
        g.check(seq, seq / 30, (0.0,) * 7)
    assert g.check(3, 1.0, (0.0,) * 7) == "stream_refused" and "behind the newest" in g.refused_why


@pytest.mark.parametrize("axis, kind, size", [(1, "velocity", 0.5), (2, "velocity", 0.5)])
def test_a_stranger_who_replaces_the_genuine_stream_is_caught_by_the_accelerometer(tmp_path, axis, kind, size):
    """The genuine publisher silenced, a stranger republishes every pose with an offset that starts moving at
    0.5 m/s (sideways; up, walking the vehicle down): one clean stream, no frame repeated, every stamp
    right, so the stream guard sees nothing; the vehicle's accelerometer did not see that velocity
    (outer_loop.inertial_check). With --no-inertial-check (the pipeline as it was on 8ba9e8e) the sideways
    one walked the vehicle 11.2 m and the upward one put it on the floor, where it disarmed: failsafe none."""
    from tools.bench.inertial_margin import spoofed_hover

    row = spoofed_hover(tmp_path, axis, kind, size)
    assert row["exit"] == 0 and row["failsafes"].get("pose_lost") == 1, row
    assert row["detected_after_s"] is not None and row["detected_after_s"] <= 1.5, row
    assert row["away_at_detection_m"] < 0.25, row          # refused before the vehicle had gone far
    # then the blind level-and-land: the velocity the chase gave it carries on (0.92 / 0.95 m measured)
    assert row["away_max_m"] < 1.5, row
