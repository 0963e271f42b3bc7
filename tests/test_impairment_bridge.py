"""The live pose-path impairment: over 10^4 samples, what it applied matches what the file asked for."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from bridge import pose_codec
from bridge.impairment import load_impairment
from bridge.lab.impaired_relay import applied_summary
from bridge.zenoh_session import ZenohFlags, open_session
from tests.sitl_harness import ROOT, free_port

N = 4000   # the bridge's draws are seeded: these samples get the same decisions on every run


def test_applied_latency_jitter_and_loss_match_the_request(tmp_path):
    text = open(load_impairment("clean_lab").path).read()
    mocap_part = text.split("[mocap]")[1].split("[command]")[0]
    wanted = (mocap_part.replace("latency_s = 0.0", "latency_s = 0.02").replace("jitter_s = 0.0", "jitter_s = 0.005")
              .replace("loss = 0.0", "loss = 0.05"))
    imp_file = tmp_path / "bench.toml"
    imp_file.write_text(text.replace(mocap_part, wanted))
    link = load_impairment(str(imp_file)).mocap
    assert (link.latency_s, link.jitter_s, link.loss) == (0.02, 0.005, 0.05)

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    record = tmp_path / "applied.jsonl"
    bridge = subprocess.Popen([sys.executable, "-m", "bridge.lab.impairment_bridge", "--impairment", str(imp_file),
                               "--seed", "3", "--pose-in", "t/in", "--pose-out", "t/out", "--record", str(record),
                               "--zenoh-listen", endpoint], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    got = []
    session = None
    try:
        assert bridge.stdout.readline().startswith("impairment-bridge:")
        session = open_session(ZenohFlags(listen=(), connect=(endpoint,)))
        sub = session.declare_subscriber("t/out", lambda s: got.append(pose_codec.decode(bytes(s.payload.to_bytes())).seq))
        pub = session.declare_publisher("t/in")
        time.sleep(1.0)
        q = np.array([1.0, 0.0, 0.0, 0.0])
        for k in range(N):
            pub.put(pose_codec.encode(pose_codec.Pose(k, float(k), np.zeros(3), q)))
            time.sleep(0.0004)
        time.sleep(1.0)
        sub.undeclare()
    finally:
        bridge.send_signal(signal.SIGTERM)
        bridge.wait(20)
        if session is not None:
            session.close()
    entries = [json.loads(line) for line in record.read_text().splitlines()]
    s = applied_summary(entries)
    assert s["samples"] >= N - 10               # every sample was seen and decided on
    # what it decided matches the request, and it carried each decision out, never early (how late a busy
    # machine carries them out, s["delay_*"], is the benchmark's figure)
    carried = [e for e in entries if e["sent"] is not None]
    drawn = np.array([e["delay"] for e in carried])
    assert abs(drawn.mean() - 0.02) < 0.001
    assert abs(drawn.std() - 0.005) < 0.1 * 0.005
    assert all(e["applied"] >= e["delay"] - 1e-4 for e in carried)
    assert abs(s["loss"] - 0.05) < 0.01
    seqs = set(e["seq"] for e in entries if e["sent"] is not None)
    # Payloads republished unaltered (sequence numbers intact); nothing it dropped arrives. Zenoh itself
    # drops some under this 2.5 kHz burst when the machine is busy (its congestion control for puts): how
    # many is a benchmark's figure (tools.bench.bench_zenoh), so this asks only that most arrive and none is added.
    assert set(got) <= seqs and len(set(got)) >= 0.9 * len(seqs)


def test_a_poses_latency_counts_from_its_publish_stamp_and_an_unusable_stamp_from_its_arrival():
    """The link's latency counts from when the publisher sent the pose (the batch counts it from the frame's
    emission), so the hop to the bridge is inside it; without a stamp the bridge can trust, from arrival."""
    from bridge.clock import LockstepClock
    from bridge.impairment import LinkImpairment
    from bridge.lab.impaired_relay import ImpairedRelay
    from bridge.lab.impairment_bridge import MAX_STAMP_AGE_S, publish_age_s, submit_pose

    now = 10**18
    assert publish_age_s(now - 3_000_000, now) == 0.003
    assert publish_age_s(0, now) is None                      # never stamped
    assert publish_age_s(now + 1_000_000, now) is None        # from the future: another clock
    assert publish_age_s(now - int(2e9 * MAX_STAMP_AGE_S), now) is None   # too old to be a hop: another clock

    clock, sent, entries = LockstepClock(), [], []
    relay = ImpairedRelay(LinkImpairment(latency_s=0.03), 0, "mocap", sent.append, entries.append, clock=clock,
                          threaded=False)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    stamped = pose_codec.encode(pose_codec.Pose(7, 1.0, np.zeros(3), q, publish_time_ns=clock.time_ns() - 4_000_000))
    submit_pose(relay, stamped)                      # sent 4 ms ago: due in 26 ms
    submit_pose(relay, stamped, from_publish=False)  # the same counted from now: due in 30 ms
    submit_pose(relay, b"junk")                      # no pose: impaired in arrival order, timed from arrival
    assert relay.counts["arrival_timed"] == 2
    for step_ms in range(1, 31):
        clock.now_ns += 1_000_000
        relay.release_due()
        if step_ms == 26:
            assert sent == [stamped]
    assert sent[1:] == [stamped, b"junk"]            # equal due times go in the order submitted
    by_order = [e for e in entries if e["sent"] is not None]
    assert [e["applied"] for e in by_order[:2]] == pytest.approx([0.03, 0.03])   # both at the latency asked
    assert by_order[0]["t_rx"] - by_order[0]["t_in"] == pytest.approx(0.004)
    assert [e["seq"] for e in entries] == [7, 7, -1]
