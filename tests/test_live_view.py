"""--foxglove: the live view's helper serves the flight's channels over Foxglove's WebSocket protocol on loopback,
and the loop's end of it never waits: a stalled or dead helper costs a counted drop, not a blocked cycle."""
from __future__ import annotations

import base64
import json
import os
import signal
import struct
import threading
import time

import numpy as np
import pytest

from bridge.live_view import LiveFeed, LiveViewError
from outer_loop.flight_log import COL, COLUMNS, PHASES

ws_client = pytest.importorskip("websockets.sync.client")
SUBPROTOCOL = "foxglove.sdk.v1"   # what foxglove-sdk's server speaks (Foxglove's app offers it)


def _feed(**kw) -> LiveFeed:
    return LiveFeed("outer_loop.flight_view", {"columns": list(COLUMNS), "name": "test"}, "127.0.0.1", 0, **kw)


def _row(i: int) -> np.ndarray:
    row = np.zeros(len(COLUMNS))
    row[COL["t_plan"]] = 0.02 * (i + 1)
    row[COL["x_hat"]], row[COL["y_hat"]], row[COL["z_hat"]] = 0.1 * i, -0.05 * i, 1.0
    row[COL["phase"]] = PHASES.index("track")
    return row


def _recv_json(ws, op: str) -> dict:
    for _ in range(20):
        msg = ws.recv(timeout=10)
        if isinstance(msg, str) and json.loads(msg)["op"] == op:
            return json.loads(msg)
    raise AssertionError(f"no {op} from the server")


def test_a_websocket_client_gets_the_advertised_channels_and_the_poses_fed_to_it():
    from mcap.records import Schema
    from mcap_protobuf.decoder import DecoderFactory

    feed = _feed()
    try:
        assert feed.url.startswith("ws://127.0.0.1:")
        with ws_client.connect(feed.url, subprotocols=[SUBPROTOCOL], open_timeout=10, close_timeout=1) as ws:
            _recv_json(ws, "serverInfo")
            channels = {c["topic"]: c for c in _recv_json(ws, "advertise")["channels"]}
            assert {"/vehicle/pose", "/reference/pose", "/tf", "/command", "/error", "/state", "/events"} <= set(channels)
            pose, state = channels["/vehicle/pose"], channels["/state"]
            assert pose["schemaName"] == "foxglove.PoseInFrame" and state["encoding"] == "json"
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": pose["id"]},
                                                                     {"id": 2, "channelId": state["id"]}]}))
            decode = DecoderFactory().decoder_for("protobuf", Schema(
                id=1, name=pose["schemaName"], encoding="protobuf", data=base64.b64decode(pose["schema"])))
            got = {1: [], 2: []}
            stop = threading.Event()

            def pace():   # the loop's rate, until both subscriptions have been served (the first records
                i = 0     # may come before the server has taken the subscription)
                while not stop.is_set():
                    feed.offer(_row(i))
                    i += 1
                    time.sleep(0.002)

            pacer = threading.Thread(target=pace)
            pacer.start()
            try:
                while len(got[1]) < 20 or len(got[2]) < 20:
                    msg = ws.recv(timeout=10)
                    if isinstance(msg, bytes) and msg[0] == 0x01:   # MessageData: op, subscription, time, payload
                        sub, ns = struct.unpack_from("<IQ", msg, 1)
                        got[sub].append((ns, msg[13:]))
            finally:
                stop.set()
                pacer.join()
        for ns, payload in got[1]:
            k = round(ns / 0.02e9) - 1
            p = decode(payload).pose.position
            assert (p.x, p.y, p.z) == (0.1 * k, -0.05 * k, 1.0)
        assert all(json.loads(payload)["phase"] == "track" for _, payload in got[2])
    finally:
        counts = feed.close()
    # a helper slower than the pacer (a busy machine) drops records, counted: never a blocked write
    assert counts["sent"] >= 40 and counts["sent"] + counts["dropped_full"] == counts["offered"]
    assert counts["dropped_dead"] == 0


def test_a_stalled_helper_costs_drops_never_a_blocked_write_and_a_dead_one_is_said_once():
    said = []
    feed = _feed(every=2, on_failure=said.append)
    try:
        os.kill(feed.proc.pid, signal.SIGSTOP)   # a helper that reads nothing (a viewer it cannot keep up with)
        for i in range(20_000):
            feed.offer(_row(i))
        c = dict(feed.counts)
        assert c["offered"] == 10_000 and c["dropped_full"] > 0 and c["sent"] + c["dropped_full"] == 10_000
        os.kill(feed.proc.pid, signal.SIGKILL)
        feed.proc.wait(10)
        for i in range(200):
            feed.offer(_row(i))
    finally:
        feed.close()
    assert feed.counts["dropped_dead"] > 0 and len(said) == 1 and "live view lost" in said[0]


def test_a_view_that_cannot_listen_refuses_before_anything_flies():
    first = _feed()
    try:
        port = int(first.url.rsplit(":", 1)[1])
        with pytest.raises(LiveViewError, match="did not start"):
            LiveFeed("outer_loop.flight_view", {"columns": list(COLUMNS)}, "127.0.0.1", port)
    finally:
        first.close()


def test_sitl_serves_its_true_state_live():
    """sitl --foxglove in lockstep (tools.flights.lockstep: sitl's real parts on a simulated clock): the vehicle at
    rest where it booted, on /sitl/truth at the view's rate."""
    from mcap.records import Schema
    from mcap_protobuf.decoder import DecoderFactory

    from tools.flights.lockstep import LockstepSitl

    vehicle = LockstepSitl(("--foxglove", "0", "--start", "0.5,-0.25,0,0"))
    try:
        url = vehicle.sitl.view.url
        with ws_client.connect(url, subprotocols=[SUBPROTOCOL], open_timeout=10, close_timeout=1) as ws:
            _recv_json(ws, "serverInfo")
            channels = {c["topic"]: c for c in _recv_json(ws, "advertise")["channels"]}
            truth = channels["/sitl/truth"]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": truth["id"]}]}))
            decode = DecoderFactory().decoder_for("protobuf", Schema(
                id=1, name=truth["schemaName"], encoding="protobuf", data=base64.b64decode(truth["schema"])))
            poses = []
            while len(poses) < 10:
                vehicle.advance(0.2)
                try:
                    msg = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                if isinstance(msg, bytes) and msg[0] == 0x01:
                    poses.append(decode(msg[13:]).pose.position)
        assert all((p.x, p.y, p.z) == (0.5, -0.25, 0.0) for p in poses)
    finally:
        report = vehicle.stop_sitl()
    assert report["live_view"]["sent"] > 0 and not report["live_view"]["dropped_dead"]
