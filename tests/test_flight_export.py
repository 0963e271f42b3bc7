"""flight-log (tools.flight_export): a qblog and a tlog opened by the field's readers, not by this project's.

Each export is read back by an independent reader: the mcap library with its protobuf and ROS 2 decoders
(every channel has a schema; counts and values match the qblog), pandas for the CSV, the PNG's header."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from outer_loop.flight_log import COL, COLUMNS, FAILSAFES, PHASES, FlightLogWriter, read_log
from tools import flight_export

mcap_reader = pytest.importorskip("mcap.reader")


@pytest.fixture(scope="module")
def qblog(tmp_path_factory):
    """A log written by the outer loop's own writer: every phase in order, each command kind, a failsafe."""
    path = tmp_path_factory.mktemp("flight") / "outer-grnn-lemniscate.qblog"
    rng = np.random.default_rng(7)
    n = 700
    writer = FlightLogWriter(path, {"scheme": "grnn", "gain_set": "grnn_stable", "trajectory": "lemniscate",
                                    "rate_hz": 500.0, "phases": PHASES, "failsafes": FAILSAFES})
    for i in range(n):
        writer.row[:] = rng.normal(size=len(COLUMNS))
        writer.row[COL["phi_imu"]:COL["theta_imu"] + 1] *= 0.2   # a lean, well inside +-pi/2
        writer.row[COL["t_plan"]] = 0.002 * (i + 1)
        writer.row[COL["phase"]] = min(i // 100, len(PHASES) - 1)
        writer.row[COL["kind"]] = (-1, -2, -3, 0, 1)[i % 5]
        writer.row[COL["failsafe"]] = FAILSAFES.index("planned_land") if i >= 550 else 0
        writer.write()
    writer.close()
    return path


def _decoded(path, factory, topics=None):
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[factory()])
        summary = reader.get_summary()
        return summary, [(ch.topic, m.log_time, d) for _, ch, m, d in reader.iter_decoded_messages(topics=topics)]


def test_the_foxglove_mcap_has_a_schema_on_every_channel_and_every_record(qblog, tmp_path):
    from mcap_protobuf.decoder import DecoderFactory

    out = tmp_path / "f.mcap"
    assert flight_export.export_mcap(qblog, out) == 700
    _, log = read_log(qblog)
    summary, msgs = _decoded(out, DecoderFactory, ["/vehicle/pose", "/reference/path"])
    schemas = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values() if ch.schema_id}
    assert len(schemas) == len(summary.channels), "a channel without a schema"
    assert schemas["/vehicle/pose"] == "foxglove.PoseInFrame" and schemas["/tf"] == "foxglove.FrameTransform"
    assert schemas["/reference/path"] == "foxglove.PosesInFrame" and schemas["/events"] == "foxglove.Log"
    counts = {summary.channels[c].topic: k for c, k in summary.statistics.channel_message_counts.items()}
    for topic in ("/vehicle/pose", "/reference/pose", "/tf", "/command", "/error", "/state", "/timing"):
        assert counts[topic] == len(log), topic
    # the phases in order, and the failsafe's start: one event each
    assert counts["/events"] == len(PHASES) + 1
    poses = [(t, d) for topic, t, d in msgs if topic == "/vehicle/pose"]
    for (t, d), row in zip(poses, log, strict=True):
        assert t == round(row[COL["t_plan"]] * 1e9)
        assert (d.pose.position.x, d.pose.position.y, d.pose.position.z) == (
            row[COL["x_hat"]], row[COL["y_hat"]], row[COL["z_hat"]])
        q = d.pose.orientation
        assert math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y ** 2 + q.z ** 2)) == pytest.approx(
            math.remainder(row[COL["psi_hat"]], 2 * math.pi), abs=1e-9)
    track = log[log[:, COL["phase"]] == PHASES.index("track")]
    (path_msg,) = [d for topic, _, d in msgs if topic == "/reference/path"]
    assert [p.position.x for p in path_msg.poses] == list(track[:, COL["x_d"]])


def test_the_foxglove_mcaps_json_channels_carry_the_records_values(qblog, tmp_path):
    import json

    out = tmp_path / "f.mcap"
    flight_export.export_mcap(qblog, out)
    _, log = read_log(qblog)
    with open(out, "rb") as f:
        reader = mcap_reader.make_reader(f)
        by_topic = {}
        for schema, ch, m in reader.iter_messages(topics=["/error", "/state", "/command"]):
            assert schema.encoding == "jsonschema" and ch.message_encoding == "json"
            by_topic.setdefault(ch.topic, []).append(json.loads(m.data))
    for row, err, state, cmd in zip(log, by_topic["/error"], by_topic["/state"], by_topic["/command"], strict=True):
        assert err["x"] == row[COL["x_d"]] - row[COL["x_hat"]]
        assert state["phase"] == PHASES[int(row[COL["phase"]])]
        assert state["failsafe"] == FAILSAFES[int(row[COL["failsafe"]])]
        assert cmd["c2"] == row[COL["c2"]] and cmd["climb_sent"] == row[COL["climb_sent"]]
    kinds = {c["kind"] for c in by_topic["/command"]}
    assert kinds == {"nothing", "level", "climb", "normalized", "direct"}


def test_the_ros2_mcap_decodes_as_ros2_messages(qblog, tmp_path):
    from mcap_ros2.decoder import DecoderFactory

    out = tmp_path / "r.mcap"
    flight_export.export_ros2(qblog, out)
    _, log = read_log(qblog)
    summary, msgs = _decoded(out, DecoderFactory)
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    types = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert types == {"/qball/pose": "geometry_msgs/msg/PoseStamped", "/qball/reference": "geometry_msgs/msg/PoseStamped",
                     "/qball/command": "qball_sitl_msgs/msg/Command", "/qball/reference_path": "nav_msgs/msg/Path",
                     "/qball/path": "nav_msgs/msg/Path"}
    poses = [d for topic, _, d in msgs if topic == "/qball/pose"]
    assert len(poses) == len(log)
    for d, row in zip(poses, log, strict=True):
        assert d.header.frame_id == "world"
        assert d.header.stamp.sec * 10 ** 9 + d.header.stamp.nanosec == round(row[COL["t_plan"]] * 1e9)
        assert (d.pose.position.x, d.pose.position.z) == (row[COL["x_hat"]], row[COL["z_hat"]])
    commands = [d for topic, _, d in msgs if topic == "/qball/command"]
    assert [list(c.u) for c in commands] == [list(r[COL["c0"]:COL["c3"] + 1]) for r in log]
    assert commands[-1].failsafe == "planned_land"
    (flown,) = [d for topic, _, d in msgs if topic == "/qball/path"]
    assert len(flown.poses) == len(log)


def test_the_csv_reads_back_with_pandas_to_the_bit(qblog, tmp_path):
    pd = pytest.importorskip("pandas")
    out = tmp_path / "f.csv"
    flight_export.export_csv(qblog, out)
    _, log = read_log(qblog)
    df = pd.read_csv(out)
    assert list(df.columns[:len(COLUMNS)]) == list(COLUMNS)
    assert np.array_equal(df[list(COLUMNS)].to_numpy(), log)
    assert list(df["phase_name"].unique()) == list(PHASES)
    assert df["failsafe_name"].iloc[-1] == "planned_land"


def test_the_command_writes_all_three_beside_the_log_and_a_png_that_is_one(qblog, tmp_path, capsys):
    assert flight_export.main([str(qblog), "--out", str(tmp_path)]) == 0
    for suffix in (".mcap", ".csv", ".png"):
        assert (tmp_path / f"{qblog.stem}{suffix}").stat().st_size > 1000
    assert (tmp_path / f"{qblog.stem}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "700 records" in capsys.readouterr().out


def test_the_command_refuses_what_is_not_a_flight_log(tmp_path, capsys):
    junk = tmp_path / "junk.qblog"
    junk.write_bytes(b"not a log\n")
    assert flight_export.main([str(junk), "--out", str(tmp_path)]) == 2
    assert "not an outer-loop log" in capsys.readouterr().err
    assert not list(tmp_path.glob("junk.*[!g]")), "nothing is written for a refused log"
    with pytest.raises(SystemExit):
        flight_export.main([str(tmp_path / "absent.qblog")])


def test_a_tlog_becomes_one_channel_and_one_csv_per_message_type(tmp_path):
    """A tlog as sitl, MAVProxy and Mission Planner write it: each packet after its big-endian microsecond
    Unix time; a garbled stretch in the middle is skipped, not fatal."""
    pd = pytest.importorskip("pandas")
    from pymavlink.dialects.v20 import ardupilotmega as mav

    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    tlog = tmp_path / "sitl.tlog"
    t0 = 1_800_000_000.0
    with open(tlog, "wb") as f:
        for i in range(50):
            t = t0 + 0.02 * i
            for msg in (mav.MAVLink_attitude_message(i * 20, 0.01 * i, -0.02 * i, 0.5, 0, 0, 0),
                        mav.MAVLink_local_position_ned_message(i * 20, 0.1 * i, 0.0, -1.0, 0, 0, 0)):
                f.write(struct.pack(">Q", int(t * 1e6)) + msg.pack(link))
            if i == 25:
                f.write(b"\x00" * 8 + b"garbage that is no frame")
    assert flight_export.main([str(tlog), "--out", str(tmp_path)]) == 0
    with open(tmp_path / "sitl.mcap", "rb") as f:
        summary = mcap_reader.make_reader(f).get_summary()
    counts = {summary.channels[c].topic: k for c, k in summary.statistics.channel_message_counts.items()}
    assert counts == {"/mavlink/ATTITUDE": 50, "/mavlink/LOCAL_POSITION_NED": 50}
    assert all(ch.schema_id for ch in summary.channels.values())
    att = pd.read_csv(tmp_path / "sitl-csv" / "ATTITUDE.csv")
    assert len(att) == 50 and att["roll"].iloc[10] == pytest.approx(0.1)
    assert att["time_unix_s"].iloc[1] == pytest.approx(t0 + 0.02, abs=1e-6)
    assert (tmp_path / "sitl.png").read_bytes()[:4] == b"\x89PNG"


def test_the_progress_line_reads_the_newest_whole_record_of_a_growing_log(tmp_path):
    """live-experiment's progress (tools.flights.flight_progress) tails the log the outer loop writes: nothing
    before the header, then always the last whole record, a torn one ignored."""
    from outer_loop.flight_log import LogTail
    from tools.flights.flight_progress import describe

    path = tmp_path / "growing.qblog"
    tail = LogTail(path)
    assert tail.last() is None and describe(None, 35.0) == ("connecting", 0.0)
    writer = FlightLogWriter(path, {"scheme": "grnn"})
    assert tail.last() is None
    for phase, t_traj in (("takeoff", -9.0), ("track", 12.5), ("land", 35.0)):
        writer.row[:] = 0.0
        writer.row[COL["phase"]], writer.row[COL["t_traj"]], writer.row[COL["z_hat"]] = PHASES.index(phase), t_traj, 0.4
        writer.write()
        assert np.array_equal(tail.last(), writer.row)
    with open(path, "ab") as f:
        f.write(b"\x00" * 17)   # a record being written
    assert describe(tail.last(), 35.0) == ("landing", 35.0)
    writer.close()
    writer.row[COL["phase"]], writer.row[COL["t_traj"]] = PHASES.index("track"), 12.5
    assert describe(writer.row, 35.0) == ("tracking", 12.5)
    writer.row[COL["phase"]] = PHASES.index("takeoff")
    assert describe(writer.row, 35.0) == ("take-off (z 0.40 m)", 0.0)
