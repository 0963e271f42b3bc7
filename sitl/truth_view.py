"""sitl --foxglove: the simulated vehicle's true state, live in Foxglove (the helper bridge.live_view starts).

Topics (frame `world`, the lab's z-up frame W of docs/MODEL.md): /sitl/truth (foxglove.PoseInFrame, the
exact pose, not the emulated mocap), /tf world -> truth (the 3D panel follows it) and /sitl/state (JSON:
velocity, armed, mode). Log times are simulation time.
"""
from __future__ import annotations

import sys

from bridge.live_view import foxglove_timestamp, nanoseconds

COLUMNS = ("t_sim", "x", "y", "z", "qw", "qx", "qy", "qz", "vx", "vy", "vz", "armed", "mode")
STATE_SCHEMA = {"title": "qball_sitl.SitlState", "type": "object",
                "properties": {name: {"type": "number"} for name in ("vx", "vy", "vz", "armed", "mode")}}


def fill(row, t: float, x, armed: bool, mode: int) -> None:
    """One record from the vehicle's state vector (sitl.rigid_body: position 0:3, velocity 3:6, quaternion 6:10)."""
    row[0] = t
    row[1:4] = x[0:3]
    row[4:8] = x[6:10]
    row[8:11] = x[3:6]
    row[11], row[12] = float(armed), float(mode)


class TruthView:
    """The helper's handler: one record on each channel."""

    def __init__(self, header: dict, context):
        import foxglove
        from foxglove import channels

        self.pose = channels.PoseInFrameChannel("/sitl/truth", context=context)
        self.tf = channels.FrameTransformChannel("/tf", context=context)
        self.state = foxglove.Channel("/sitl/state", schema=STATE_SCHEMA, context=context)

    def __call__(self, row) -> None:
        from foxglove.messages import FrameTransform, Pose, PoseInFrame, Quaternion, Vector3

        ns, stamp = nanoseconds(row[0]), foxglove_timestamp(row[0])
        position = Vector3(x=float(row[1]), y=float(row[2]), z=float(row[3]))
        rotation = Quaternion(w=float(row[4]), x=float(row[5]), y=float(row[6]), z=float(row[7]))
        self.pose.log(PoseInFrame(timestamp=stamp, frame_id="world", pose=Pose(position=position, orientation=rotation)),
                      log_time=ns)
        self.tf.log(FrameTransform(timestamp=stamp, parent_frame_id="world", child_frame_id="truth",
                                   translation=position, rotation=rotation), log_time=ns)
        self.state.log({"vx": float(row[8]), "vy": float(row[9]), "vz": float(row[10]), "armed": float(row[11]),
                        "mode": float(row[12])}, log_time=ns)


if __name__ == "__main__":
    from bridge.live_view import serve

    sys.exit(serve(TruthView))
