"""The inertial check's margin and its detection bound, measured (outer_loop.inertial_check).

    python -m tools.bench.inertial_margin --update-doc docs/HARDWARE.md

Every flight is the real `sitl` and `outer-loop` in lockstep (tools.flights.lockstep).

1. False-alarm margin: the lab ensemble's draws (sensing, rotors, balance,
   mass, gusts, the IMU's noise and bias), the payload step and the gusty
   room, each flying the lemniscate and the circle with ECPD and GRNN. No
   one spoofs: the peak velocity gap per axis is what the limit must clear.
2. Detection: a stranger between the mocap and the outer loop (the genuine
   publisher silenced: what the stream guard cannot see) republishes every
   pose with an offset that, from 2 s into a 1 m hover, either moves at a
   constant velocity (a step in velocity: the slow spoof of issue 27) or
   accelerates steadily, sideways (y) or up (z: the poses say the vehicle
   is higher than it is, so it is walked down, towards the floor). For each: when the
   check refused the stream, how far the true vehicle had gone from where
   it should be by then and over the whole flight, and the same spoof with
   the check off.

Prints the tables; --record writes them as JSON, --update-doc rewrites the
section of docs/HARDWARE.md between its markers.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from bridge import pose_codec
from outer_loop import inertial_check
from sitl.ensemble import load_ensemble
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile
from tools.flights.lockstep import LockstepFlight
from tools.study.tune import dump_gains

BEGIN, END = "<!-- inertial-margin:begin -->", "<!-- inertial-margin:end -->"
MITM_KEY = "qball/stranger/pose"   # what the outer loop listens to in the detection runs
SPOOF_START_S = 2.0                # into the track phase
HOVER_S = 20.0


def _toml(values: dict) -> str:
    """A scenario's values as TOML: its top-level keys, then a table per section (tools.study.tune.dump_gains
    writes each)."""
    top = [k for k, v in values.items() if not isinstance(v, dict)]
    return dump_gains(values, top) + "".join(f"\n[{k}]\n" + dump_gains(sec, list(sec))
                                             for k, sec in values.items() if isinstance(sec, dict))


def _flight(work: Path, scenario_file: str, scheme: str, trajectory: str, seed: int, extra_outer=(),
            duration: float | None = None):
    report = work / "outer.json"
    outer = ["--scheme", scheme, "--trajectory", trajectory, "--log", str(work / "outer.qblog"),
             "--report", str(report), *extra_outer]
    if duration is not None:
        outer += ["--duration", str(duration), "--settle", "0.5"]
    return LockstepFlight(("--warmup", "0.5", "--scenario", scenario_file, "--seed", str(seed)), outer), report


def margin_runs(draws: int, work: Path) -> list[dict]:
    profile = load_profile("qball2")
    ensemble = load_ensemble("lab")
    cases = [(f"lab draw {d.index}", d.scenario, d.seed) for d in ensemble.draws(profile, "test", draws)]
    cases += [(name, load_scenario(name), 0) for name in ("payload", "gusty")]
    rows = []
    for label, scenario, seed in cases:
        path = work / "scenario.toml"
        path.write_text(_toml(scenario.values))
        for trajectory in ("lemniscate", "circle"):
            for scheme in ("ecpd", "grnn"):
                flight, report = _flight(work, str(path), scheme, trajectory, seed)
                r = flight.fly()
                rep = json.loads(report.read_text())
                ic = rep["inertial_check"]
                rows.append({"case": label, "trajectory": trajectory, "scheme": scheme, "exit": r["returncode"],
                             "peak_m_s": ic["peak_velocity_gap_m_s"], "failed": ic["failed"],
                             "bias_flu_m_s2": ic["bias_flu_m_s2"], "failsafes": rep["failsafe_events"]})
                print(f"  {label:14s} {trajectory:10s} {scheme:5s} peak {ic['peak_velocity_gap_m_s']} "
                      f"{'FALSE ALARM' if ic['failed'] else ''}", file=sys.stderr, flush=True)
    return rows


def spoofed_hover(work: Path, axis: int, kind: str, size: float, check: bool = True) -> dict:
    """The lab hover with a man in the middle from SPOOF_START_S into the track phase: offset size*t (kind
    "velocity", m/s) or size*t^2/2 (kind "acceleration", m/s^2) along axis (1: y, 2: z, up: the vehicle is walked
    down)."""
    flight, report = _flight(work, "lab", "ecpd", "hover", 0,
                             ("--pose-key", MITM_KEY, *(() if check else ("--no-inertial-check",))), HOVER_S)
    session = flight.session()
    pub = session.declare_publisher(MITM_KEY)
    began: list[float] = []

    def relay(sample):
        pose = pose_codec.decode(bytes(sample.payload.to_bytes()))
        if not began and flight.phase() == "track":
            began.append(pose.capture_time_s + SPOOF_START_S)
        t = pose.capture_time_s - began[0] if began else -1.0
        off = 0.0 if t <= 0 else (size * t if kind == "velocity" else 0.5 * size * t * t)
        position = pose.position.copy()
        position[axis] += off
        pub.put(pose_codec.encode(dataclasses.replace(pose, position=position)))

    session.declare_subscriber(flight.keys.mocap_pose, relay)
    r = flight.fly()
    rep = json.loads(report.read_text())
    truth = np.array(sorted(flight.truth))      # (capture, x, y, z, psi)
    ic = rep.get("inertial_check") or {}
    t0 = began[0] if began else float("nan")
    hover_z = float(np.median(truth[(truth[:, 0] > t0 - 1.5) & (truth[:, 0] < t0), 3])) if began else 0.0

    def away(until):
        seg = truth[(truth[:, 0] >= t0) & (truth[:, 0] <= until)]
        if not len(seg):
            return 0.0
        d = np.abs(seg[:, 1 + axis] - (hover_z if axis == 2 else 0.0))
        return float(d.max())

    failed_at = ic.get("failed_at_s")
    return {"axis": "yz"[axis - 1], "kind": kind, "size": size, "check": check, "exit": r["returncode"],
            "detected_after_s": None if failed_at is None else round(failed_at - t0, 3),
            "away_at_detection_m": None if failed_at is None else round(away(failed_at), 3),
            "away_max_m": round(away(float("inf")), 3), "min_z_m": round(float(truth[:, 3].min()), 3),
            "failsafes": rep["failsafe_events"]}


SPOOFS = [("velocity", v) for v in (0.1, 0.2, 0.3, 0.5)] + [("acceleration", a) for a in (0.05, 0.1, 0.2, 0.5)]


def detection_runs(work: Path) -> list[dict]:
    rows = []
    for axis in (1, 2):
        for kind, size in SPOOFS:
            for check in (True, False):
                row = spoofed_hover(work, axis, kind, size, check)
                rows.append(row)
                print(f"  {row}", file=sys.stderr, flush=True)
    return rows


def markdown(result: dict) -> str:
    m = result["margin"]
    alarms = sum(1 for r in m if r["failed"])
    scales = "; ".join(f"{h:g} s: {list(lim)}" for h, lim in result["scales"])
    lines = [f"Limits per half-window (x, y, z, m/s), {scales}. False-alarm margin, {len(m)} unspoofed flights "
             f"(lab ensemble test draws 0-{result['draws'] - 1}, the payload step, the gusty room; lemniscate and "
             f"circle; ECPD and GRNN): {alarms} false alarms; the peak velocity gaps:", ""]
    for h, _ in result["scales"]:
        peaks = np.array([r["peak_m_s"][f"{h:g}s"] for r in m])
        worst = [m[int(i)] for i in peaks.argmax(axis=0)]
        lines.append(f"- {h:g} s: x {peaks[:, 0].max():.3f}, y {peaks[:, 1].max():.3f}, z {peaks[:, 2].max():.3f} "
                     f"m/s ({', '.join(' '.join((w['case'], w['trajectory'], w['scheme'])) for w in worst)})")
    lines += ["", "| spoof (from 2 s into a 1 m hover) | axis | check | refused after [s] | truth off at refusal [m] "
              "| truth off, whole flight [m] | failsafes |", "|---|---|---|---|---|---|---|"]
    for r in result["detection"]:
        unit = "m/s" if r["kind"] == "velocity" else "m/s^2"
        lines.append(f"| {r['kind']} {r['size']:g} {unit} | {r['axis']} | {'on' if r['check'] else 'off'} | "
                     f"{r['detected_after_s'] if r['detected_after_s'] is not None else 'not refused'} | "
                     f"{r['away_at_detection_m'] if r['away_at_detection_m'] is not None else '-'} | "
                     f"{r['away_max_m']} | "
                     f"{', '.join(f'{k} {v}' for k, v in r['failsafes'].items()) or 'none'} |")
    lines += ["", "z is up: the poses say the vehicle is higher than it is, so it is walked down; on the floor "
              "(truth off by the hover height) its landing detector disarms it while the outer loop believes it hovers "
              "(`disarmed`). `stale_pose`, `pose_lost`: the stream refused, the vehicle levelled and landed."]
    return "\n".join(lines) + "\n"


def update_doc(doc: Path, result: dict) -> None:
    text = doc.read_text()
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    doc.write_text(f"{head}{BEGIN}\n{markdown(result)}{END}{tail}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--draws", type=int, default=8, help="lab ensemble test draws for the margin")
    ap.add_argument("--record", type=Path, help="write the result as JSON")
    ap.add_argument("--update-doc", type=Path, help="rewrite the section of this file between its markers")
    ap.add_argument("--from-record", type=Path, help="no flights: the tables of a recorded result")
    ap.add_argument("--margin-only", action="store_true",
                    help="the unspoofed flights only, with the limits off: the peaks the limits are chosen above")
    args = ap.parse_args(argv)
    if args.margin_only:
        inertial_check.SCALES = tuple((h, (float("inf"),) * 3) for h, _ in inertial_check.SCALES)
        with tempfile.TemporaryDirectory() as tmp:
            rows = margin_runs(args.draws, Path(tmp))
        for h, _ in inertial_check.SCALES:
            peaks = np.array([r["peak_m_s"][f"{h:g}s"] for r in rows])
            print(f"half-window {h:g} s: peak x {peaks[:, 0].max():.3f} y {peaks[:, 1].max():.3f} "
                  f"z {peaks[:, 2].max():.3f} m/s over {len(rows)} flights")
        return 0
    if args.from_record:
        result = json.loads(args.from_record.read_text())
    else:
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            print("false-alarm margin:", file=sys.stderr)
            margin = margin_runs(args.draws, work)
            print("detection:", file=sys.stderr)
            result = {"draws": args.draws, "scales": [[h, list(lim)] for h, lim in inertial_check.SCALES],
                      "margin": margin, "detection": detection_runs(work)}
    if args.record:
        args.record.write_text(json.dumps(result, indent=1) + "\n")
    print(markdown(result))
    if args.update_doc:
        update_doc(args.update_doc, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
