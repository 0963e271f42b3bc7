"""flight-log: a flight's logs in the formats the field's tools open.

    flight-log results/live/<run>/outer-grnn-lemniscate.qblog            # -> .mcap, .csv, .png beside it
    flight-log FLIGHT.qblog --ros2                                         # and -ros2.mcap (ROS 2 CDR)
    flight-log results/live/<run>/sitl.tlog                               # MAVLink: .mcap, one CSV per type, .png

- MCAP (Foxglove): the outer loop's records as Foxglove's well-known schemas and typed JSON channels
  (outer_loop.flight_view lists the topics); open it in Foxglove (File > Open local file) or
  PlotJuggler. Written by foxglove-sdk, the same channels its live view serves.
- MCAP (ROS 2, --ros2): geometry_msgs/msg/PoseStamped for the estimate and the reference,
  nav_msgs/msg/Path for the tracked reference and the flown path, and qball_sitl_msgs/msg/Command for
  what the cycle sent, CDR-encoded with their definitions in the file (ros2msg), so `ros2 bag info`,
  rosbags and Foxglove decode them without this package. Written by mcap-ros2-support.
- CSV: one row per record, every column of the log at full precision, plus the phase, failsafe and
  command kind by name (pandas.read_csv, MATLAB readtable).
- PNG: the path, each axis against its reference with the phases shaded, and the errors.

A tlog (sitl --tlog, MAVProxy, Mission Planner: each MAVLink message after its 64-bit microsecond
Unix time) becomes one JSON channel per message type (its fields as pymavlink decodes them), one
CSV per message type in a folder, and a PNG of ATTITUDE and LOCAL_POSITION_NED where it has them.
Timestamps: a qblog's are its plan time (outer_loop.flight_view), a tlog's its own Unix times.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from outer_loop.flight_log import FAILSAFES, PHASES, read_log
from bridge.live_view import nanoseconds
from outer_loop.flight_view import FlightChannels, kind_name, name_of, tracked_reference

ROS2_PREFIX = "/qball"
# ROS 2 message definitions (ros2msg, as `ros2 interface show` prints them, dependencies after a line of =),
# each the standard package's text; qball_sitl_msgs/Command is this project's and says what its fields are.
_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_POINT = "float64 x\nfloat64 y\nfloat64 z\n"
_QUAT = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
_POSE = "Point position\nQuaternion orientation\n"


def _msgdef(main: str, deps: dict[str, str]) -> str:
    sep = "=" * 80
    return main + "".join(f"{sep}\nMSG: {name}\n{text}" for name, text in deps.items())


_POSE_DEPS = {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME, "geometry_msgs/Pose": _POSE,
              "geometry_msgs/Point": _POINT, "geometry_msgs/Quaternion": _QUAT}
ROS2_MSGDEFS = {
    "geometry_msgs/msg/PoseStamped": _msgdef("std_msgs/Header header\nPose pose\n", _POSE_DEPS),
    "nav_msgs/msg/Path": _msgdef("std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses\n",
                                 {"geometry_msgs/PoseStamped": "std_msgs/Header header\nPose pose\n",
                                  **_POSE_DEPS}),
    "qball_sitl_msgs/msg/Command": _msgdef(
        "# What the outer loop's cycle sent (docs/PROGRAMS.md, the flight log).\n"
        "std_msgs/Header header\n"
        "string kind          # nothing, level, climb, normalized (u in [-1, 1]^4), direct (F, tau_x, tau_y, tau_z)\n"
        "float64[4] u         # the law's output, as the kind says\n"
        "float64 roll_sent    # roll asked of the vehicle after the clamps [rad]\n"
        "float64 pitch_sent   # pitch asked [rad]\n"
        "float64 climb_sent   # climb rate asked [m/s]\n"
        "string phase\n"
        "string failsafe\n",
        {"std_msgs/Header": _HEADER, "builtin_interfaces/Time": _TIME}),
}


# -- the outer loop's log --------------------------------------------------------------------------

def _flight(qblog) -> tuple[dict, np.ndarray]:
    """A qblog's (metadata, records): read from its path, or as already read (flight-log reads it once for all)."""
    return qblog if isinstance(qblog, tuple) else read_log(qblog)


def export_mcap(qblog: Path, out: Path) -> int:
    """The Foxglove MCAP of a qblog; returns the number of records written."""
    import foxglove

    meta, log = _flight(qblog)
    out.unlink(missing_ok=True)
    ctx = foxglove.Context()
    with foxglove.open_mcap(out, context=ctx) as writer:
        writer.write_metadata("flight", {k: json.dumps(v) for k, v in meta.items()})
        flight = FlightChannels(meta["columns"], ctx)
        ref = tracked_reference(meta["columns"], log)
        if ref is not None:
            flight.reference_path(float(log[0, flight.col["t_plan"]]), ref[1])
        for row in log:
            flight.record(row)
    return len(log)


def _ros2_pose(t: float, x, y, z, roll, pitch, yaw) -> dict:
    from bridge.frames import quat_of_euler

    w, qx, qy, qz = quat_of_euler(float(roll), float(pitch), float(yaw))
    return {"header": _ros2_header(t),
            "pose": {"position": {"x": float(x), "y": float(y), "z": float(z)},
                     "orientation": {"x": qx, "y": qy, "z": qz, "w": w}}}


def _ros2_header(t: float) -> dict:
    sec, nanosec = divmod(nanoseconds(t), 1_000_000_000)
    return {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": "world"}


def export_ros2(qblog: Path, out: Path) -> int:
    """The ROS 2 MCAP of a qblog (CDR, ros2msg schemas); returns the number of records written."""
    from mcap_ros2.writer import Writer

    meta, log = _flight(qblog)
    col = {c: i for i, c in enumerate(meta["columns"])}

    def c(row, name):
        return float(row[col[name]]) if name in col else 0.0

    with open(out, "wb") as f:
        writer = Writer(f)
        schema = {name: writer.register_msgdef(name, text) for name, text in ROS2_MSGDEFS.items()}
        writer.add_metadata("flight", {k: json.dumps(v) for k, v in meta.items()})
        pose, path, command = (schema["geometry_msgs/msg/PoseStamped"], schema["nav_msgs/msg/Path"],
                               schema["qball_sitl_msgs/msg/Command"])
        ref = tracked_reference(meta["columns"], log)
        if ref is not None:
            t0 = c(log[0], "t_plan")
            writer.write_message(f"{ROS2_PREFIX}/reference_path", path, {
                "header": _ros2_header(t0),
                "poses": [_ros2_pose(t0, x, y, z, 0.0, 0.0, psi) for x, y, z, psi in ref[1]]},
                log_time=nanoseconds(t0), publish_time=nanoseconds(t0))
        for row in log:
            t = c(row, "t_plan")
            ns = nanoseconds(t)
            writer.write_message(f"{ROS2_PREFIX}/pose", pose, _ros2_pose(
                t, c(row, "x_hat"), c(row, "y_hat"), c(row, "z_hat"), c(row, "phi_imu"), c(row, "theta_imu"),
                c(row, "psi_hat")), log_time=ns, publish_time=ns)
            writer.write_message(f"{ROS2_PREFIX}/reference", pose, _ros2_pose(
                t, c(row, "x_d"), c(row, "y_d"), c(row, "z_d"), 0.0, 0.0, c(row, "psi_d")),
                log_time=ns, publish_time=ns)
            writer.write_message(f"{ROS2_PREFIX}/command", command, {
                "header": _ros2_header(t), "kind": kind_name(c(row, "kind")),
                "u": [c(row, f"c{i}") for i in range(4)], "roll_sent": c(row, "phi_sent"),
                "pitch_sent": c(row, "theta_sent"), "climb_sent": c(row, "climb_sent"),
                "phase": name_of(PHASES, c(row, "phase")), "failsafe": name_of(FAILSAFES, c(row, "failsafe"))},
                log_time=ns, publish_time=ns)
        if len(log):
            t_end = c(log[-1], "t_plan")
            writer.write_message(f"{ROS2_PREFIX}/path", path, {
                "header": _ros2_header(t_end),
                "poses": [_ros2_pose(c(r, "t_plan"), c(r, "x_hat"), c(r, "y_hat"), c(r, "z_hat"), 0.0, 0.0,
                                     c(r, "psi_hat")) for r in log]},
                log_time=nanoseconds(t_end), publish_time=nanoseconds(t_end))
        writer.finish()
    return len(log)


def export_csv(qblog: Path, out: Path) -> int:
    """Every column at full precision (%.17g reads back to the same float64), then the names."""
    meta, log = _flight(qblog)
    col = {c: i for i, c in enumerate(meta["columns"])}
    names = [[name_of(PHASES, r[col["phase"]]), name_of(FAILSAFES, r[col["failsafe"]]),
              kind_name(r[col["kind"]])] for r in log]
    with open(out, "w", newline="") as f:
        f.write(",".join([*meta["columns"], "phase_name", "failsafe_name", "kind_name"]) + "\n")
        for row, named in zip(log, names, strict=True):
            f.write(",".join([*("%.17g" % v for v in row), *named]) + "\n")
    return len(log)


def export_png(qblog: Path, out: Path) -> None:
    """The summary figure: path, x/y/z/yaw against their references with the phases shaded, errors."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    meta, log = _flight(qblog)
    col = {c: i for i, c in enumerate(meta["columns"])}
    t = log[:, col["t_plan"]]
    fig = plt.figure(figsize=(12, 8), layout="constrained")
    grid = fig.add_gridspec(3, 3)
    ax_path = fig.add_subplot(grid[:2, 0])
    ax_path.plot(log[:, col["x_d"]], log[:, col["y_d"]], "k--", lw=1, label="reference")
    ax_path.plot(log[:, col["x_hat"]], log[:, col["y_hat"]], "C0", lw=1.2, label="estimate")
    ax_path.set(xlabel="x [m]", ylabel="y [m]", aspect="equal", title="path (world, z up)")
    ax_path.legend(loc="best")
    phases = log[:, col["phase"]]
    for k, (axis, unit) in enumerate((("x", "m"), ("y", "m"), ("z", "m"), ("psi", "rad"))):
        ax = fig.add_subplot(grid[k // 2, 1 + k % 2])
        ax.plot(t, log[:, col[f"{axis}_d"]], "k--", lw=1, label="reference")
        ax.plot(t, log[:, col[f"{axis}_hat"]], "C0", lw=1.2, label="estimate")
        _shade_phases(ax, t, phases)
        ax.set(xlabel="plan time [s]", ylabel=f"{axis} [{unit}]")
    ax_err = fig.add_subplot(grid[2, :])
    for axis, style in (("x", "C0"), ("y", "C1"), ("z", "C2")):
        ax_err.plot(t, log[:, col[f"{axis}_d"]] - log[:, col[f"{axis}_hat"]], style, lw=1, label=f"{axis}d - {axis}")
    _shade_phases(ax_err, t, phases)
    ax_err.set(xlabel="plan time [s]", ylabel="error [m]")
    ax_err.legend(loc="upper right", ncols=3)
    fig.suptitle(f"{meta.get('scheme', '?')} ({meta.get('gain_set', '?')}) on {meta.get('trajectory', '?')}: "
                 f"{len(log)} records, {Path(out).stem}")
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _shade_phases(ax, t: np.ndarray, phases: np.ndarray) -> None:
    """The tracking phase shaded; the other phases' starts marked and named at the top."""
    if len(t) == 0:
        return
    starts = np.flatnonzero(np.r_[True, phases[1:] != phases[:-1]])
    ends = np.r_[starts[1:], len(t) - 1]
    for s, e in zip(starts, ends, strict=True):
        name = name_of(PHASES, phases[s])
        if name == "track":
            ax.axvspan(t[s], t[e], color="0.92", zorder=0)
        ax.axvline(t[s], color="0.7", lw=0.6, zorder=0)
        ax.text(t[s], 1.0, f" {name}", transform=ax.get_xaxis_transform(), fontsize=7, color="0.4",
                va="top", ha="left")


# -- a MAVLink telemetry log -----------------------------------------------------------------------

def read_tlog(tlog: Path) -> dict[str, list[tuple[float, dict]]]:
    """Message type -> [(Unix time [s], fields)], in the file's order; BAD_DATA dropped and counted."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega", robust_parsing=True)
    by_type: dict[str, list[tuple[float, dict]]] = {}
    bad = 0
    while (m := conn.recv_match()) is not None:
        kind = m.get_type()
        if kind == "BAD_DATA":
            bad += 1
            continue
        fields = {k: v for k, v in m.to_dict().items() if k != "mavpackettype"}
        by_type.setdefault(kind, []).append((float(m._timestamp), fields))
    conn.close()
    if bad:
        print(f"{tlog}: {bad} undecodable stretches skipped", file=sys.stderr)
    return by_type


def _json_type(v) -> dict:
    if isinstance(v, bool):
        return {"type": "boolean"}
    if isinstance(v, (int, float)):
        return {"type": "number"}
    if isinstance(v, list):
        return {"type": "array", "items": _json_type(v[0]) if v else {}}
    return {"type": "string"}


def _jsonable(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None   # JSON has no NaN: an absent value
    if isinstance(v, (bytes, bytearray)):
        return v.decode("latin-1")
    if isinstance(v, list):
        return [_jsonable(x) for x in v]
    return v


def export_tlog(tlog: Path, out_mcap: Path, out_csv_dir: Path, out_png: Path) -> dict[str, int]:
    """A tlog's messages to MCAP (JSON channel per type, /mavlink/<TYPE>), CSVs and a PNG; counts by type."""
    import csv

    import foxglove

    by_type = read_tlog(tlog)
    out_mcap.unlink(missing_ok=True)
    ctx = foxglove.Context()
    with foxglove.open_mcap(out_mcap, context=ctx):
        channels = {}
        for kind, msgs in by_type.items():
            schema = {"title": kind, "type": "object",
                      "properties": {k: _json_type(v) for k, v in msgs[0][1].items()}}
            channels[kind] = foxglove.Channel(f"/mavlink/{kind}", schema=schema, context=ctx)
        # one pass in time order across types, as the file holds them
        ordered = sorted(((t, kind, i) for kind, msgs in by_type.items() for i, (t, _) in enumerate(msgs)))
        for t, kind, i in ordered:
            channels[kind].log({k: _jsonable(v) for k, v in by_type[kind][i][1].items()},
                               log_time=int(round(t * 1e9)))
    out_csv_dir.mkdir(parents=True, exist_ok=True)
    for kind, msgs in by_type.items():
        with open(out_csv_dir / f"{kind}.csv", "w", newline="") as f:
            w = csv.writer(f)
            names = list(msgs[0][1])
            w.writerow(["time_unix_s", *names])
            for t, fields in msgs:
                w.writerow([repr(t), *(repr(fields.get(k)) if isinstance(fields.get(k), float) else fields.get(k)
                                       for k in names)])
    _tlog_png(by_type, out_png, Path(tlog).name)
    return {k: len(v) for k, v in by_type.items()}


# What a tlog's summary plots, where the log has it: (message, fields, axis label).
TLOG_PANELS = (("ATTITUDE", ("roll", "pitch", "yaw"), "attitude [rad] (FRD)"),
               ("LOCAL_POSITION_NED", ("x", "y", "z"), "position [m] (NED)"),
               ("SET_ATTITUDE_TARGET", ("thrust",), "thrust field sent (0..1)"),
               ("VFR_HUD", ("alt", "climb"), "altitude [m], climb [m/s]"))


def _tlog_png(by_type: dict, out: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [p for p in TLOG_PANELS if by_type.get(p[0])] or [TLOG_PANELS[0]]
    fig, axes = plt.subplots(len(panels), 1, figsize=(10, 2.2 + 2.2 * len(panels)), sharex=True,
                             layout="constrained", squeeze=False)
    t0 = min((msgs[0][0] for msgs in by_type.values()), default=0.0)
    for ax, (kind, fields, label) in zip(axes[:, 0], panels, strict=True):
        msgs = by_type.get(kind, [])
        if not msgs:
            ax.text(0.5, 0.5, f"none of {', '.join(p[0] for p in TLOG_PANELS)} in this log", ha="center",
                    va="center", transform=ax.transAxes)
        for name in fields if msgs else ():
            ax.plot([t - t0 for t, _ in msgs], [m[name] for _, m in msgs], lw=1, label=name)
        ax.set(ylabel=label, title=f"{kind} ({len(msgs)} messages)")
        if msgs:
            ax.legend(loc="upper right", ncols=3)
    axes[-1, 0].set_xlabel("time from the log's first message [s]")
    fig.suptitle(title)
    fig.savefig(out, dpi=110)
    plt.close(fig)


# -- the command -----------------------------------------------------------------------------------

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="flight-log", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("log", type=Path, help="an outer-loop flight log (.qblog) or a MAVLink telemetry log (.tlog)")
    ap.add_argument("--out", type=Path, help="the folder to write into (default: beside the log)")
    ap.add_argument("--ros2", action="store_true", help="also write <name>-ros2.mcap with ROS 2 messages (CDR)")
    ap.add_argument("--only", choices=("mcap", "csv", "png"), action="append",
                    help="write only these (repeatable; default: all three)")
    args = ap.parse_args(argv)
    if not args.log.is_file():
        ap.error(f"{args.log}: no such file")
    out_dir = args.out or args.log.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = out_dir / args.log.stem
    wanted = set(args.only or ("mcap", "csv", "png"))
    try:
        if args.log.suffix == ".tlog":
            counts = export_tlog(args.log, stem.with_suffix(".mcap"), out_dir / f"{args.log.stem}-csv",
                                 stem.with_suffix(".png"))
            print(f"{args.log}: {sum(counts.values())} messages of {len(counts)} types -> "
                  f"{stem.with_suffix('.mcap')}, {out_dir / (args.log.stem + '-csv')}/, {stem.with_suffix('.png')}")
            return 0
        flight = read_log(args.log)   # a file that is not a flight log is refused before any is written
        exports = {"mcap": (export_mcap, stem.with_suffix(".mcap")),
                   "ros2": (export_ros2, stem.with_name(stem.name + "-ros2.mcap")),
                   "csv": (export_csv, stem.with_suffix(".csv")), "png": (export_png, stem.with_suffix(".png"))}
        written = []
        for what in ("mcap", "ros2", "csv", "png"):
            if what in wanted or (what == "ros2" and args.ros2):
                export, path = exports[what]
                export(flight, path)
                written.append(path)
    except (ValueError, KeyError, OSError) as e:
        print(f"flight-log: {args.log}: {e}", file=sys.stderr)
        return 2
    print(f"{args.log}: {len(flight[1])} records -> " + ", ".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
