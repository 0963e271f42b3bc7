"""A flight as Foxglove reads it: the outer loop's per-cycle record (outer_loop.flight_log) as typed messages.

One mapping for both places a flight is looked at: `flight-log` writes it to an MCAP file
(tools.flight_export) and `--foxglove PORT` serves it live (bridge.live_view). Each is a
foxglove.Context with one sink, an MCAP writer or the SDK's WebSocket server; the channels
and messages are the same.

Topics (frame `world`: the lab's right-handed z-up frame W of docs/MODEL.md, metres and radians):

- /vehicle/pose       foxglove.PoseInFrame   the outer loop's estimate (x_hat ... psi_hat); roll and pitch
                                             from the vehicle's ATTITUDE where the log has it (outer-loop
                                             --identify), else zero
- /reference/pose     foxglove.PoseInFrame   the trajectory's point (x_d ... psi_d), level
- /tf                 foxglove.FrameTransform world -> vehicle, so the 3D panel follows the vehicle
- /reference/path     foxglove.PosesInFrame  the whole tracked reference, once, at the first record
- /command            JSON  what the cycle sent: kind, the law's output c0..c3, roll/pitch/climb asked
- /error              JSON  reference minus estimate, per axis and yaw (wrapped)
- /state              JSON  phase, failsafe (names), trajectory time, wall time
- /timing             JSON  pose age, pose sequence, cycle in->out time, lateness
- /velocity           JSON  the estimate's rates
- /events             foxglove.Log  each change of phase or failsafe, as a line

Time: every message's log time is the record's plan time t_plan (the flight's own clock, seconds from
the plan's start, as nanoseconds), so a file and its qblog index the same instants.
"""
from __future__ import annotations

import math

import numpy as np

from bridge.frames import quat_of_euler, wrap_angle
from bridge.live_view import foxglove_timestamp, nanoseconds
from outer_loop.flight_log import FAILSAFES, PHASES

FRAME = "world"
VEHICLE_FRAME = "vehicle"
# What the cycle sent, by the log's `kind` (outer_loop.cycle_step SENT_*, outer_loop.laws.common kinds).
KIND_NAMES = {-1: "nothing", -2: "level", -3: "climb", 0: "normalized", 1: "direct"}


def _object_schema(fields: dict[str, str], title: str) -> dict:
    return {"title": title, "type": "object",
            "properties": {name: {"type": kind} for name, kind in fields.items()}}


# The JSON channels: topic -> (field -> JSON type), the fields every message of the topic has.
JSON_TOPICS = {
    "/command": {"kind": "string", "c0": "number", "c1": "number", "c2": "number", "c3": "number",
                 "roll_sent": "number", "pitch_sent": "number", "climb_sent": "number"},
    "/error": {"x": "number", "y": "number", "z": "number", "yaw": "number"},
    "/state": {"phase": "string", "failsafe": "string", "t_plan": "number", "t_traj": "number",
               "realtime": "number"},
    "/timing": {"pose_age_ms": "number", "pose_seq": "number", "in_out_us": "number", "lateness_us": "number"},
    "/velocity": {"vx": "number", "vy": "number", "vz": "number", "yaw_rate": "number"},
}
POSE_TOPICS = ("/vehicle/pose", "/reference/pose")


def name_of(names: tuple, value: float) -> str:
    """The name a log column's index stands for; an index outside the table is said, not raised."""
    i = int(value)
    return names[i] if 0 <= i < len(names) else f"unknown({i})"


def kind_name(value: float) -> str:
    """The name of the log's `kind` (what the cycle sent); a value outside the table is said, not raised."""
    i = int(value)
    return KIND_NAMES.get(i, f"unknown({i})")


class FlightChannels:
    """The channels of one flight in one foxglove.Context; record() logs one qblog row on each."""

    def __init__(self, columns, context):
        import foxglove
        from foxglove import channels

        self.col = {c: i for i, c in enumerate(columns)}
        missing = {"t_plan", "x_hat", "x_d", "phase", "failsafe", "kind"} - set(self.col)
        if missing:
            raise ValueError(f"a flight log without the columns {sorted(missing)}")
        self.pose = {t: channels.PoseInFrameChannel(t, context=context) for t in POSE_TOPICS}
        self.tf = channels.FrameTransformChannel("/tf", context=context)
        self.path = channels.PosesInFrameChannel("/reference/path", context=context)
        self.events = channels.LogChannel("/events", context=context)
        self.json = {t: foxglove.Channel(t, schema=_object_schema(f, "qball_sitl." + t.strip("/").title()),
                                         context=context)
                     for t, f in JSON_TOPICS.items()}
        self.last_phase = self.last_failsafe = None

    def reference_path(self, t_plan: float, points: np.ndarray) -> None:
        """The tracked reference (rows x, y, z, psi) as one PosesInFrame."""
        from foxglove.messages import PosesInFrame

        self.path.log(PosesInFrame(timestamp=foxglove_timestamp(t_plan), frame_id=FRAME,
                                   poses=[_pose(x, y, z, 0.0, 0.0, psi) for x, y, z, psi in points]),
                      log_time=nanoseconds(t_plan))

    def record(self, row) -> None:
        from foxglove.messages import FrameTransform, Log, LogLevel, Pose, PoseInFrame

        v = {c: float(row[i]) for c, i in self.col.items()}
        t = v["t_plan"]
        ns, stamp = nanoseconds(t), foxglove_timestamp(t)
        roll, pitch = v.get("phi_imu", 0.0), v.get("theta_imu", 0.0)
        est = (v["x_hat"], v["y_hat"], v["z_hat"], v["psi_hat"])
        ref = (v["x_d"], v["y_d"], v["z_d"], v["psi_d"])
        position, orientation = _pose_parts(*est[:3], roll, pitch, est[3])   # the quaternion once, for both
        self.pose["/vehicle/pose"].log(PoseInFrame(timestamp=stamp, frame_id=FRAME,
                                                   pose=Pose(position=position, orientation=orientation)), log_time=ns)
        self.pose["/reference/pose"].log(PoseInFrame(timestamp=stamp, frame_id=FRAME,
                                                     pose=_pose(*ref[:3], 0.0, 0.0, ref[3])), log_time=ns)
        self.tf.log(FrameTransform(timestamp=stamp, parent_frame_id=FRAME, child_frame_id=VEHICLE_FRAME,
                                   translation=position, rotation=orientation), log_time=ns)
        for topic, msg in self.messages(v).items():
            self.json[topic].log(msg, log_time=ns)
        phase, failsafe = name_of(PHASES, v["phase"]), name_of(FAILSAFES, v["failsafe"])
        if phase != self.last_phase or failsafe != self.last_failsafe:
            level = LogLevel.Info if failsafe in ("none", "planned_land") else LogLevel.Warning
            self.events.log(Log(timestamp=stamp, level=level, name="outer-loop",
                                message=f"phase {phase}, failsafe {failsafe}"), log_time=ns)
            self.last_phase, self.last_failsafe = phase, failsafe

    @staticmethod
    def messages(v: dict) -> dict:
        """The JSON messages of one record (v: column -> value), by topic: JSON_TOPICS' fields, each present."""
        return {
            "/command": {"kind": kind_name(v["kind"]),
                         "c0": v["c0"], "c1": v["c1"], "c2": v["c2"], "c3": v["c3"],
                         "roll_sent": v.get("phi_sent", 0.0), "pitch_sent": v.get("theta_sent", 0.0),
                         "climb_sent": v.get("climb_sent", 0.0)},
            "/error": {"x": v["x_d"] - v["x_hat"], "y": v["y_d"] - v["y_hat"], "z": v["z_d"] - v["z_hat"],
                       "yaw": wrap_angle(v["psi_d"] - v["psi_hat"])},
            "/state": {"phase": name_of(PHASES, v["phase"]), "failsafe": name_of(FAILSAFES, v["failsafe"]),
                       "t_plan": v["t_plan"], "t_traj": v["t_traj"], "realtime": v["realtime"]},
            "/timing": {"pose_age_ms": v["pose_age_ms"], "pose_seq": v["pose_seq"], "in_out_us": v["in_out_us"],
                        "lateness_us": v["lateness_us"]},
            "/velocity": {"vx": v["vx_hat"], "vy": v["vy_hat"], "vz": v["vz_hat"], "yaw_rate": v["psidot_hat"]},
        }


def tracked_reference(columns, log: np.ndarray) -> tuple[float, np.ndarray] | None:
    """(first plan time, rows of x_d, y_d, z_d, psi_d) over the records in the tracking phase, or None."""
    col = {c: i for i, c in enumerate(columns)}
    track = log[log[:, col["phase"]] == PHASES.index("track")]
    if len(track) == 0:
        return None
    return float(track[0, col["t_plan"]]), track[:, [col["x_d"], col["y_d"], col["z_d"], col["psi_d"]]]


def _pose_parts(x, y, z, roll, pitch, yaw):
    """(foxglove Vector3, Quaternion) of a pose given by position and ZYX Euler angles."""
    from foxglove.messages import Quaternion, Vector3

    w, qx, qy, qz = quat_of_euler(float(roll), float(pitch), float(yaw))
    if not all(math.isfinite(a) for a in (x, y, z, w)):
        x = y = z = math.nan   # a non-finite record is shown as absent, never as the origin
    return Vector3(x=float(x), y=float(y), z=float(z)), Quaternion(x=qx, y=qy, z=qz, w=w)


def _pose(x, y, z, roll, pitch, yaw):
    from foxglove.messages import Pose

    position, orientation = _pose_parts(x, y, z, roll, pitch, yaw)
    return Pose(position=position, orientation=orientation)


class LiveFlight:
    """The live view's handler (bridge.live_view.serve): each record on its channels, and the reference
    tracked so far re-sent as the path once a second (a viewer that joins late still sees it)."""

    PATH_EVERY_S = 1.0

    def __init__(self, header: dict, context):
        self.flight = FlightChannels(header["columns"], context)
        self.track = PHASES.index("track")
        self.points: list[tuple[float, float, float, float]] = []
        self.next_path = 0.0

    def __call__(self, row) -> None:
        c = self.flight.col
        self.flight.record(row)
        if int(row[c["phase"]]) == self.track:
            self.points.append((row[c["x_d"]], row[c["y_d"]], row[c["z_d"]], row[c["psi_d"]]))
        t = float(row[c["t_plan"]])
        if self.points and t >= self.next_path:
            self.flight.reference_path(t, np.array(self.points))
            self.next_path = t + self.PATH_EVERY_S


if __name__ == "__main__":
    import sys

    from bridge.live_view import serve

    sys.exit(serve(LiveFlight))
