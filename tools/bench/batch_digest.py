"""The batch flights' digest: did a change that should not move any result move one?

    python -m tools.bench.batch_digest [--out FILE] [--compare FILE] [--limit N]

Flies a fixed set of batch flights (tools.flights.batch_flight) and prints, for each, its
case and a hash of its log, counters and status, then a total over all of them. The set:
every gain file in outer_loop/gains on both trajectories on its own vehicle (lab scenario,
seed 0), and the four paper laws on the gusty, payload and nominal scenarios and under the
poor_wifi and mocap_outage impairments. A change meant to keep every result to the bit (a
faster kernel, a refactor) is run before and after: `--out before.txt` on the old code,
`--compare before.txt` on the new, which names each case that differs and exits 1 if any does.
About two seconds of flying on a warm numba cache (a minute or so compiling on a cold one).
"""
from __future__ import annotations

import argparse
import hashlib
import sys
import tomllib
from pathlib import Path

from bridge.impairment import load_impairment
from outer_loop.references import by_name
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile
from tools.flights.batch_flight import FlightSetup, fly

GAINS_DIR = Path(__file__).resolve().parents[2] / "outer_loop" / "gains"
PAPER_GAINS = ("grnn_stable", "ecpd_paper", "amrc_paper", "annc_paper")
# Counted but never flown: a frame's duplicate is refused by the estimator (batch_flight.impair_mocap).
NOT_HASHED = ("frames_duplicated",)


def cases() -> list[tuple[str, str, str, str, int, str | None]]:
    """(vehicle, scenario, gains, trajectory, seed, impairment) of every flight of the digest, in its order."""
    out = []
    for path in sorted(GAINS_DIR.glob("*.toml")):
        vehicle = tomllib.loads(path.read_text())["vehicle"]
        for trajectory in ("lemniscate", "circle"):
            out.append((vehicle, "lab", path.stem, trajectory, 0, None))
    for gains in PAPER_GAINS:
        for scenario in ("gusty", "payload", "nominal"):
            out.append(("qball2", scenario, gains, "lemniscate", 3, None))
        out.append(("qball2", "lab", gains, "lemniscate", 1, "poor_wifi"))
        out.append(("qball2", "lab", gains, "circle", 2, "mocap_outage"))
    return out


def flight_hash(case) -> str:
    vehicle, scenario, gains, trajectory, seed, impairment = case
    r = fly(FlightSetup(load_profile(vehicle), load_scenario(scenario), gains, by_name(trajectory), seed=seed,
                        impairment=load_impairment(impairment) if impairment else None))
    counters = sorted((k, v) for k, v in r.counters.items() if k not in NOT_HASHED)
    return hashlib.sha256(r.log.tobytes() + repr(counters).encode() + bytes([r.status])).hexdigest()[:16]


def digest_lines(limit: int | None = None) -> list[str]:
    """One line a flight, "<case> <hash>", then "TOTAL <flights> <hash of the hashes>"."""
    total = hashlib.sha256()
    lines = []
    chosen = cases()[:limit]
    for case in chosen:
        h = flight_hash(case)
        total.update(h.encode())
        lines.append(" ".join(str(v) for v in case) + " " + h)
    lines.append(f"TOTAL {len(chosen)} {total.hexdigest()[:16]}")
    return lines


def differences(before: list[str], after: list[str]) -> list[str]:
    """The cases whose hash differs, or that only one side flew."""
    def by_case(lines):
        return {ln.rsplit(" ", 1)[0]: ln.rsplit(" ", 1)[1] for ln in lines if ln and not ln.startswith("TOTAL")}
    a, b = by_case(before), by_case(after)
    return [f"{case}: {a.get(case, 'not flown')} -> {b.get(case, 'not flown')}"
            for case in sorted(set(a) | set(b)) if a.get(case) != b.get(case)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, help="write the digest here too")
    ap.add_argument("--compare", type=Path, help="an earlier digest: name every case that differs, exit 1 if any")
    ap.add_argument("--limit", type=int, help="only the first N cases (a quick look)")
    args = ap.parse_args(argv)
    if args.limit is not None and args.limit < 1:
        ap.error("--limit must be at least 1")
    before = None
    if args.compare is not None:
        try:
            before = args.compare.read_text().splitlines()
        except OSError as e:
            ap.error(f"--compare {args.compare}: {e.strerror}")
    lines = digest_lines(args.limit)
    print("\n".join(lines))
    if args.out is not None:
        args.out.write_text("\n".join(lines) + "\n")
    if before is None:
        return 0
    diff = differences(before, lines)
    for d in diff:
        print(f"differs: {d}", file=sys.stderr)
    print(f"{len(diff)} of {len(lines) - 1} flights differ from {args.compare}", file=sys.stderr)
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
