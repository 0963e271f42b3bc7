"""The flight runners, and one way to call them: `fly(scheme, trajectory, ...)` returns a Flight
(tools.flights.result) however it was flown.

- how="batch": the compiled loop (tools.flights.batch_flight), in this process, far faster than real time
  (tools.bench.bench_batch measures it);
- how="lockstep": the real `sitl` and `outer-loop` code in this process on one simulated clock
  (tools.flights.lockstep): the live programs' code paths, the same on every run;
- how="live": both as real processes in real time over TCP and Zenoh (tools.flights.live_experiment);
- how="ardupilot": outer-loop against ArduPilot's own SITL binary (tools.flights.ardupilot_flight; the
  binary named by `binary` or ARDUPILOT_SITL), in the mocap layout of docs/HARDWARE.md.

    from tools.flights import fly
    flight = fly("grnn", "lemniscate", scenario="lab", seed=0)
    print(flight.status, flight.scores())
"""
from __future__ import annotations

import tempfile
from pathlib import Path

HOW = ("batch", "lockstep", "live", "ardupilot")


def fly(scheme: str, trajectory: str = "lemniscate", scenario: str = "lab", seed: int = 0, how: str = "batch",
        gains: str | None = None, duration_s: float = 35.0, out: str | Path | None = None,
        binary: str | Path | None = None):
    """Fly `scheme` (a law: ecpd, amrc, annc, grnn, amrc_embedded, annc_embedded) on the QBall 2 over a
    trajectory (a name or a file) and a scenario (a name or a file), with its default gain set or `gains`
    (against ArduPilot: the ArduCopter profile's set, and ArduPilot's own simulator in place of the scenario).
    lockstep and live flights write their logs to `out` (a new temporary directory by default)."""
    from outer_loop.laws import LAWS
    from tools.flights.result import of_batch, of_process

    if how not in HOW:
        raise ValueError(f"how={how!r}: one of {HOW}")
    if scheme not in LAWS:
        raise ValueError(f"scheme {scheme!r}: one of {tuple(LAWS)}")
    gain_set = gains or LAWS[scheme].default_gains
    if how == "batch":
        from outer_loop.references import by_name
        from sitl.scenario import load_scenario
        from sitl.vehicle_profile import load_profile
        from tools.flights.batch_flight import FlightSetup, fly as fly_batch

        return of_batch(fly_batch(FlightSetup(load_profile("qball2"), load_scenario(scenario), gain_set,
                                              by_name(trajectory), seed=seed, duration_s=duration_s)))
    out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix=f"qball-{how}-"))
    if how == "lockstep":
        from tools.flights import lockstep

        r = lockstep.fly(scheme, trajectory, scenario, seed, out, duration=duration_s,
                         extra_outer=("--gains", gain_set))
    elif how == "live":
        from tools.flights.live_experiment import fly_live

        r = fly_live(scheme, trajectory, scenario, seed, out, gain_set, duration_s)
    else:
        import os

        from tools.flights.ardupilot_flight import fly as fly_ardupilot

        binary = binary or os.environ.get("ARDUPILOT_SITL")
        if not binary:
            raise ValueError("how='ardupilot' needs the SITL binary: binary= or ARDUPILOT_SITL (docs/HARDWARE.md)")
        # the vehicle's own gain sets (its profile's) unless named
        r = fly_ardupilot(Path(binary), "mocap", scheme, out, trajectory, duration_s,
                          extra_outer=("--gains", gains) if gains else ())
    return of_process(r, how, scheme, trajectory)
