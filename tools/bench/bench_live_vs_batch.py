"""Live against batch under every shipped impairment profile: the batch flight stands for the live one.

    python -m tools.bench.bench_live_vs_batch [--scheme grnn] [--trajectory lemniscate] [--profiles a,b] [--repeats N]
    python -m tools.bench.bench_live_vs_batch --lockstep [--duration 20]
    python -m tools.bench.bench_live_vs_batch --lockstep --profiles pose_moderate[,b] [--seeds 0,1,2]

For each profile (bridge/impairments), one live flight through the whole impairment
(tools.flights.live_experiment.fly_live: the pose bridge, the MAVLink proxy, loop jitter, busy
workers, in real time) and the batch flight of the same scenario, seed and profile
(tools.flights.batch_flight); per axis the live/batch RMS ratio over 10-35 s, and whether the
live run hit a failsafe (a run that did is not a like-for-like comparison: the batch
flight decides its failsafes on its own draws). About a minute per profile and repeat;
with --repeats N each profile flies N times on the same seed, and the spread of the live
RMS over those flights (largest / smallest, per axis) says how far the host's own timing
moves a live flight that nothing else changes.

For a profile that impairs the pose link only, a second comparison: the live flight's
poses reach its outer loop later than the lockstep pair's do under the same profile (the
real Zenoh hop from the pose bridge to the outer loop, the bridge's sender thread, and
sitl's own lateness; the hop from sitl to the bridge lies inside the latency asked for,
which the bridge counts from each pose's publish stamp: the "+ms" column, the mean pose
age while tracking, live minus lockstep), and the batch twin is flown again with that much
more pose latency ("at +ms"). It is a diagnosis, not the standing comparison: it says
whether what the batch flight leaves out is the host's transport latency, measured on this
very flight. Every live flight also says how punctual its host was: the share of CPU the
hypervisor stole while it flew ("stolen", tools.flights.host_cpu) and the worse of sitl's and the
outer loop's wake-up lateness p99 [ms]; the summary gives the largest departure over all
flights without a failsafe, and again over those whose two loops kept time (lateness p99
under 1 ms): a flight its host did not let run in real time says more about the host than
about the batch flight.

With --lockstep: the two programs in lockstep (tools.flights.lockstep: their real parts, faster
than real time, no impairment) against batch, for the four schemes on the lemniscate and
the circle, as signed per-axis differences (about 30 s in all). With --lockstep and
--profiles: the lockstep pair under each profile's pose link and loop jitter (the live
pose bridge's relay on the simulated clock) against its batch twin, for each seed: the
impaired pipeline without the host's real-time scheduling, which tells a live flight's
difference from its batch twin that is the host's from one that is the code's. A profile
that impairs the MAVLink links or loads the CPU is named and skipped (live only).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from bridge.impairment import IMPAIRMENTS_DIR, load_impairment
from outer_loop.laws import LAWS
from outer_loop.flight_log import COL, PHASES, read_log
from tools.flights.host_cpu import percent
from tools.flights.live_experiment import batch_score, fly_live

AXES = ("x", "y", "z", "psi_deg")


def tracking_pose_age_ms(log_path) -> float:
    """The mean age of the pose each cycle used while tracking [ms] (outer-loop's pose_age_ms). The mean,
    not the median: a cycle's age moves in steps of its period, and the median of such values jumps a whole
    step where the mean moves smoothly."""
    _, log = read_log(log_path)
    track = log[:, COL["phase"]] == PHASES.index("track")
    return float(np.mean(log[track, COL["pose_age_ms"]]))


# A loop kept its schedule through a flight when its wake-up lateness p99 stayed under half its 2 ms period;
# in a slow phase of a virtual machine's host (tools.flights.host_cpu) it grows to many periods.
ON_TIME_P99_MS = 1.0


def kept_time(host: dict) -> bool:
    """Whether both loops kept their schedule (tools.flights.live_experiment.host_timing)."""
    late = (host["sitl_lateness_p99_ms"], host["outer_lateness_p99_ms"])
    return all(v is not None and v < ON_TIME_P99_MS for v in late)


def host_columns(host: dict) -> str:
    """The flight's host timing (tools.flights.live_experiment.host_timing): the CPU share the hypervisor stole [%] and
    the worse of the two loops' lateness p99 [ms]."""
    stolen = percent(host["stolen_share"])
    late = [v for v in (host["sitl_lateness_p99_ms"], host["outer_lateness_p99_ms"]) if v is not None]
    return f"{stolen:>8s}" + (f"{max(late):10.2f}" if late else f"{'n/a':>10s}")


def ratios(score: dict, batch: dict) -> list[float]:
    """Per axis (AXES), a flight's RMS over its batch twin's."""
    return [score[a] / batch[a] if batch[a] > 0 else float("inf") for a in AXES]


def unplanned_failsafes(report: Path) -> dict:
    """The failsafes an outer-loop --report counted, but its planned landing."""
    events = json.loads(report.read_text())["failsafe_events"] if report.exists() else {}
    return {k: v for k, v in events.items() if k != "planned_land"}


def with_pose_latency(imp, extra_s: float):
    """The same impairment with extra_s more pose latency: the same draws (the jitter, losses and bursts
    come from the same stream in the same order), each pose extra_s later (less where the jitter had
    clipped its added latency at zero)."""
    return imp.with_mocap(latency_s=imp.mocap.latency_s + extra_s)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scheme", default="grnn", choices=sorted(LAWS))
    ap.add_argument("--trajectory", default="lemniscate")
    ap.add_argument("--scenario", default="lab")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--profiles", help="comma-separated (default: every file in bridge/impairments)")
    ap.add_argument("--lockstep", action="store_true", help="lockstep against batch, four schemes, two trajectories")
    ap.add_argument("--repeats", type=int, default=1, help="live flights per profile, same seed")
    ap.add_argument("--seeds", help="comma-separated, with --lockstep --profiles (default: --seed)")
    ap.add_argument("--duration", type=float, default=35.0, help="seconds of trajectory (scored from 10 s)")
    args = ap.parse_args(argv)
    if args.lockstep and args.profiles:
        seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else [args.seed]
        return lockstep_impaired_table(args.scheme, args.trajectory, args.scenario, seeds, args.profiles.split(","),
                                       args.duration)
    if args.lockstep:
        return lockstep_table(args.scenario, args.seed, args.duration)
    profiles = args.profiles.split(",") if args.profiles else sorted(p.stem for p in IMPAIRMENTS_DIR.glob("*.toml"))
    return live_table(args.scheme, args.trajectory, args.scenario, args.seed, profiles, args.repeats)


def live_table(scheme: str, trajectory: str, scenario: str, seed: int, profiles: list[str], repeats: int) -> int:
    from tools.flights import lockstep

    gains = LAWS[scheme].default_gains
    print(f"{scheme.upper()}:{gains} on {trajectory}, scenario {scenario}, seed {seed}; live/batch RMS over 10-35 s")
    print(f"{'profile':16s}" + "".join(f"{a + ' l/b':>12s}" for a in AXES) + f"{'+ms':>7s}"
          + "".join(f"{a + ' at +ms':>15s}" for a in AXES) + f"{'stolen':>8s}{'late p99':>10s}   live failsafes")
    worst, worst_on_time, flights, on_time, spread = 0.0, 0.0, 0, 0, {}
    for profile in profiles:
        imp, scores, lockstep_age = load_impairment(profile), [], None
        if imp.pose_only:
            with tempfile.TemporaryDirectory() as tmp:
                lockstep_age = tracking_pose_age_ms(lockstep.fly(scheme, trajectory, scenario, seed, Path(tmp),
                                                                 impairment=profile)["log"])
        for _ in range(repeats):
            with tempfile.TemporaryDirectory() as tmp:
                report = Path(tmp) / "outer.json"
                live = fly_live(scheme, trajectory, scenario, seed, Path(tmp), impairment=profile,
                                extra_outer=("--report", str(report)))
                failsafes = unplanned_failsafes(report)
                live_age = tracking_pose_age_ms(live["log"]) if live.get("score") is not None else None
            if live.get("score") is None:
                print(f"{profile:16s}" + f"{'no score: ' + str(live.get('score_error') or live['returncode']):>48s}"
                      + " " * 74 + host_columns(live["host"]) + f"   {failsafes or 'none'}")
                continue
            twin_timing = {"preflight_s": live.get("plan_zero_sim_s")}   # this flight's batch twin
            r = ratios(live["score"], batch_score(gains, trajectory, scenario, seed, profile, **twin_timing))
            if not failsafes:
                departure = max(abs(v - 1.0) for v in r)
                flights += 1
                worst = max(worst, departure)
                scores.append([live["score"][a] for a in AXES])
                if kept_time(live["host"]):
                    on_time += 1
                    worst_on_time = max(worst_on_time, departure)
            at_measured = ""
            if lockstep_age is not None:
                extra_ms = live_age - lockstep_age
                twin = batch_score(gains, trajectory, scenario, seed, with_pose_latency(imp, extra_ms / 1e3),
                                   **twin_timing)
                at_measured = f"{extra_ms:7.2f}" + "".join(f"{v:15.3f}" for v in ratios(live["score"], twin))
            print(f"{profile:16s}" + "".join(f"{v:12.3f}" for v in r) + f"{at_measured:67s}"
                  + host_columns(live["host"]) + f"   {failsafes or 'none'}")
        if len(scores) > 1:
            spread[profile] = [max(col) / min(col) for col in zip(*scores, strict=True)]
    print(f"largest |live/batch - 1| over the {flights} flights without a failsafe: {worst * 100:.1f} %")
    print(f"  over the {on_time} of them whose loops kept time (lateness p99 under {ON_TIME_P99_MS:g} ms in both): "
          + (f"{worst_on_time * 100:.1f} %" if on_time else "none did"))
    for profile, v in spread.items():
        print(f"{profile}: live RMS largest/smallest over its flights without a failsafe, same seed: "
              + "  ".join(f"{a} {x:.3f}" for a, x in zip(AXES, v, strict=True)))
    return 0


def lockstep_table(scenario: str, seed: int, duration: float) -> int:
    from tools.flights import lockstep

    print(f"lockstep against batch, scenario {scenario}, seed {seed}, {duration:g} s of trajectory scored from "
          "10 s: 100 (lockstep/batch - 1) % per axis")
    print(f"{'trajectory':12s}{'scheme':8s}" + "".join(f"{a:>10s}" for a in AXES))
    worst = 0.0
    for trajectory in ("lemniscate", "circle"):
        for scheme in ("grnn", "ecpd", "amrc", "annc"):
            with tempfile.TemporaryDirectory() as tmp:
                live = lockstep.fly(scheme, trajectory, scenario, seed, Path(tmp), duration=duration)
            batch = batch_score(LAWS[scheme].default_gains, trajectory, scenario, seed, duration=duration)
            if live.get("score") is None:
                print(f"{trajectory:12s}{scheme:8s}  no score: {live.get('score_error') or live['returncode']}")
                continue
            d = [100.0 * (live["score"][a] / batch[a] - 1.0) for a in AXES]
            worst = max(worst, max(abs(v) for v in d))
            print(f"{trajectory:12s}{scheme:8s}" + "".join(f"{v:+10.2f}" for v in d))
    print(f"largest |lockstep/batch - 1|: {worst:.2f} %")
    return 0


def lockstep_against_batch(scheme: str, trajectory: str, scenario: str, seed: int, profile: str,
                           duration: float = 35.0, settle_s: float = 4.0) -> dict:
    """One lockstep flight under a pose-only profile and its batch twin: the per-axis ratios ("ratios", None
    without a score, and why in "no_score"), the lockstep outer loop's failsafes but the planned landing, and
    what the pose relay did ("pose_link")."""
    from tools.flights import lockstep

    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "outer.json"
        flown = lockstep.fly(scheme, trajectory, scenario, seed, Path(tmp), duration=duration, impairment=profile,
                             extra_outer=("--settle", str(settle_s), "--report", str(report)))
        failsafes = unplanned_failsafes(report)
    out = {"failsafes": failsafes, "pose_link": flown["pose_link"], "ratios": None,
           "no_score": flown.get("score_error") or flown["returncode"]}
    if flown.get("score") is not None:
        batch = batch_score(LAWS[scheme].default_gains, trajectory, scenario, seed, profile, duration=duration,
                            settle_s=settle_s)
        out["ratios"] = dict(zip(AXES, ratios(flown["score"], batch), strict=True))
    return out


def lockstep_impaired_table(scheme: str, trajectory: str, scenario: str, seeds: list[int], profiles: list[str],
                            duration: float) -> int:
    print(f"{scheme.upper()}:{LAWS[scheme].default_gains} on {trajectory}, scenario {scenario}; lockstep/batch RMS "
          f"over 10-{duration:g} s, the pose link and loop jitter of each profile")
    print(f"{'profile':16s}{'seed':>6s}" + "".join(f"{a + ' ls/b':>12s}" for a in AXES) + "   lockstep failsafes")
    worst = 0.0
    for profile in profiles:
        if not load_impairment(profile).pose_only:
            print(f"{profile:16s}  impairs the MAVLink links or loads the CPU: a live flight only")
            continue
        for seed in seeds:
            r = lockstep_against_batch(scheme, trajectory, scenario, seed, profile, duration)
            failsafes = r["failsafes"] or "none"
            if r["ratios"] is None:
                print(f"{profile:16s}{seed:6d}  no score: {r['no_score']}   {failsafes}")
                continue
            if not r["failsafes"]:
                worst = max(worst, max(abs(v - 1.0) for v in r["ratios"].values()))
            print(f"{profile:16s}{seed:6d}" + "".join(f"{r['ratios'][a]:12.3f}" for a in AXES) + f"   {failsafes}")
    print(f"largest |lockstep/batch - 1| over the flights without a failsafe: {worst * 100:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
