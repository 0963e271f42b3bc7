"""Hostile and unlucky pose streams (issue 12, defects 2-4): nothing a publisher sends can blind,
displace or stall the outer loop; what it refuses is counted and the failsafes see the truth."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bridge import pose_codec as pc
from outer_loop.cycle import LAND_NOW, LEVEL, LOST_POSE_S, NO_ALARM, POSE_LOST, STALE_POSE_S, TRACK, decide
from outer_loop.estimator import PoseEstimator, load_estimator
from outer_loop.pose_input import PoseInput
from tests.test_outer_loop_parts import _ring

Q = np.array([1.0, 0.0, 0.0, 0.0])
RATE = 30.0


def _pose(seq, t, x=0.0, source=0, flags=pc.FLAG_TRACKING_VALID):
    return pc.encode(pc.Pose(seq, t, np.array([x, 0.0, 1.0]), Q, flags=flags, source_id=source))


def _fly(stream, t0=1000.0):
    """Feed (payload, arrival time) pairs, one take per arrival, as the loop does; the estimator after."""
    pi, est = PoseInput(report=lambda text: None), PoseEstimator(load_estimator())
    for payload, t_rx in stream:
        for capture, pose, _ in pi.take(_ring([payload]), now_rt=t_rx):
            est.update(capture, np.array(pose))
    return pi, est


def _real(n, t0=1000.0, latency=0.012, x=lambda t: 0.0):
    """n frames of a vehicle at x(t), captured at 30 Hz, arriving `latency` later."""
    return [(_pose(k, t0 + k / RATE, x(k / RATE)), t0 + k / RATE + latency) for k in range(n)]


def test_a_future_stamped_pose_is_refused_and_the_real_stream_goes_on():
    stream = _real(30)
    stream.insert(10, (_pose(999, 1000.0 + 3600.0), stream[9][1] + 0.001))   # an hour ahead
    pi, est = _fly(stream)
    assert pi.counters()["rejected"] == {"capture_in_future": 1}
    assert est.rejected == 0 and pi.accepted == 30
    _, age = est.output(stream[-1][1] + 0.001)
    assert 0.0 <= age < 0.02                                  # today: -3600 s, and no failsafe fired


@pytest.mark.parametrize("age", [math.nan, -0.5, -1e-9, math.inf, LOST_POSE_S + 0.01])
def test_the_cycle_lands_on_any_age_that_is_not_finite_non_negative_and_below_the_bound(age):
    phase, failsafe, action = decide(TRACK, age, STALE_POSE_S, LOST_POSE_S, True, False, False, True, -1,
                                     False, NO_ALARM, False, False)
    assert (failsafe, action) == (POSE_LOST, LAND_NOW)


def test_a_stale_but_usable_age_levels():
    _, _, action = decide(TRACK, STALE_POSE_S + 0.01, STALE_POSE_S, LOST_POSE_S, True, False, False, True, -1,
                          False, NO_ALARM, False, False)
    assert action == LEVEL


def test_a_mocap_host_whose_clock_runs_ahead_is_refused_until_its_offset_is_given():
    ahead = [(p, t_rx - 5.0) for p, t_rx in _real(10)]        # the source's clock is 5 s ahead of ours
    pi, _ = _fly(ahead)
    assert pi.accepted == 0 and pi.counters()["rejected"] == {"capture_in_future": 10}
    pi = PoseInput(clock_offset_s=-5.0, report=lambda text: None)
    for payload, t_rx in ahead:
        pi.take(_ring([payload]), now_rt=t_rx)
    assert pi.accepted == 10


def test_tracking_invalid_poses_and_other_sources_are_refused_and_the_source_is_pinned():
    reports = []
    pi = PoseInput(report=reports.append)
    payloads = [_pose(0, 10.0), _pose(1, 10.03, flags=0), _pose(2, 10.06, source=7), _pose(3, 10.09, source=7),
                _pose(4, 10.1)]
    got = pi.take(_ring(payloads), now_rt=10.2)
    assert [g[2] for g in got] == [0, 4]
    assert pi.counters()["rejected"] == {"tracking_invalid": 1, "other_source": 2}
    assert sum("source id 7" in r for r in reports) == 1      # reported once, loudly
    assert PoseInput(source_id=7, report=lambda text: None).take(_ring(payloads), now_rt=10.2)[0][2] == 2


def test_a_second_publisher_0_3_m_off_never_moves_the_estimate():
    """Under the same source id, numbering its own frames: the genuine frames are then far behind its newest,
    and the stream is refused as a whole (outer_loop.stream_guard); numbering them as the genuine stream does,
    see tests/test_pose_spoofing.py."""
    real = _real(90)
    impostor = [(_pose(5000 + k, t - 0.005, x=0.3), t + 0.0005) for k, (_, t) in enumerate(real)]
    stream = sorted(real + impostor, key=lambda e: e[1])
    pi, est = _fly(stream)
    assert pi.counters()["stream_refused"] and pi.rejected["stream_refused"] >= 85
    out, _ = est.output(real[-1][1])
    assert abs(out[0]) < 0.01                                 # a5dd7e6: 2.7 m off in flight


def test_one_pose_9_km_away_is_refused_and_a_real_stream_is_taken_up_again_after_a_gap():
    stream = _real(30)
    stream.insert(15, (_pose(200, 1000.0 + 14.5 / RATE, x=9000.0), stream[14][1] + 0.001))   # a new frame number
    _, est = _fly(stream)
    assert est.refusals["innovation_gate"] == 1
    assert abs(est.output(stream[-1][1])[0][0]) < 0.01
    # after a 1 s gap the vehicle may have moved 0.5 m: the gate has widened with the gap
    later = [(_pose(100 + k, 1002.0 + k / RATE, 0.5), 1002.012 + k / RATE) for k in range(5)]
    _, est = _fly(stream + later)
    assert est.refusals["innovation_gate"] == 1 and abs(est.output(later[-1][1])[0][0] - 0.5) < 0.05


def test_a_flood_costs_a_bounded_amount_of_work_per_cycle_and_is_counted():
    pi = PoseInput(report=lambda text: None)
    decoded = []
    flood = [_pose(k, 10.0 + k * 1e-5) for k in range(10_000)]
    receive = _ring(flood)
    counting = lambda: decoded.append(1) or receive()   # noqa: E731 - count what the loop pulls
    for _ in range(3):
        pi.take(counting, now_rt=10.2)
    assert len(decoded) == 3 * pi.max_per_cycle                # today: every sample, in the Zenoh thread
    assert pi.counters()["flood_cycles"] == 3


def _stamped(seq, t_capture, t_publish):
    return pc.encode(pc.Pose(seq, t_capture, np.array([0.0, 0.0, 1.0]), Q, publish_time_ns=int(t_publish * 1e9)))


def test_the_clock_offset_is_measured_from_the_stream_and_used_when_asked():
    """A mocap host 5 s ahead: in host mode every pose is refused, with the offset measured to say why; in
    stream mode the offset is measured from the first poses (fastest arrival - publish) and ages are right."""
    ahead = 5.0
    stream = [(_stamped(k, 1000.0 + ahead + k / RATE, 1000.0 + ahead + k / RATE + 0.005),
               1000.0 + k / RATE + 0.005 + 0.0003 * (k % 3)) for k in range(30)]
    host = PoseInput(report=lambda text: None)
    for payload, t_rx in stream:
        host.take(_ring([payload]), now_rt=t_rx)
    assert host.accepted == 0 and host.clock_offset_measured_s == pytest.approx(-ahead, abs=1e-6)
    measured = PoseInput(report=lambda text: None, measure_clock=True)
    got = []
    for k, (payload, t_rx) in enumerate(stream):
        got += measured.take(_ring([payload]), now_rt=t_rx)
        if k == 9:
            assert measured.lock_clock() == pytest.approx(-ahead, abs=1e-6)
    assert measured.rejected == {"clock_unmeasured": 10} and len(got) == 20
    ages = [t_rx - capture for (capture, _, _), (_, t_rx) in zip(got, stream[10:], strict=True)]
    assert min(ages) >= 0.005 - 1e-6 and max(ages) < 0.0062       # the source's own 5 ms latency is kept


def test_a_capture_after_its_publish_time_is_refused():
    pi = PoseInput(report=lambda text: None)
    assert pi.admit(_stamped(1, 1003600.0, 1000.0), 1000.01) is None
    assert pi.rejected == {"bad_stamps": 1}


def test_a_publisher_cycling_source_ids_grows_no_memory():
    reports = []
    pi = PoseInput(report=reports.append)
    pi.take(_ring([_pose(0, 10.0)]), now_rt=10.01)            # pins source 0
    for k in range(1000):
        pi.take(_ring([_pose(k, 10.0, source=1 + k)]), now_rt=10.01)
    assert pi.rejected["other_source"] == 1000 and len(pi._other_sources) == 16 and len(reports) == 17
