"""sitl's own inner-loop responses, measured exactly as `outer-loop --identify` measures a real autopilot's.

    python -m tools.bench.response_probe --vehicle arducopter_quad     (or px4_quad)

In process, on the simulated clock (no sockets, no real time), the identify
flight of outer-loop is flown against sitl's vehicle and autopilot
(sitl.simulation.Simulation): the profile's ECPD gain set closed around the pose
estimator fed by sitl's emulated mocap, the same flight plan (closed take-off,
a hover), the same command encoding and sitl's decoding of it, the same
excitation (outer_loop.identify) added to the targets, and the log's columns
fitted by the same function (identify.analyse). Printed beside the profile's
[measured] figures (the real autopilot's) with the ratio.
"""
from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from bridge import frames
from bridge.attitude_target import ClimbScale
from bridge.autopilot_dialect import PX4
from bridge.command_encoding import CommandScale, NormalizedEncoder
from bridge.lab import runbook
from bridge.px4_attitude_target import ThrustClimb
from outer_loop import identify
from outer_loop.estimator import PoseEstimator, load_estimator
from outer_loop.flight_log import COL, COLUMNS, PHASES
from outer_loop.flight_plan import TRACK, FlightPlan
from outer_loop.laws import Law, gains_for
from outer_loop.references import by_name
from sitl.simulation import Simulation
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile



def encoder_of(profile, sim) -> NormalizedEncoder:
    """The encoder outer-loop builds for this vehicle: a PX4's with the run-book's hover thrust (as flown on the
    binary), ArduCopter's otherwise."""
    v = profile.values
    climb = ClimbScale(v["limits"]["climb_up_max_m_s"], v["limits"]["climb_down_max_m_s"])
    thrust_climb = None
    if sim.dialect is PX4:
        hover = {p.name: p.value for p in runbook.load_runbook(runbook.PX4_RUNBOOK)}["MPC_THR_HOVER"]
        sim.params.set("MPC_THR_HOVER", hover)
        thrust_climb = ThrustClimb(hover, v["embedded"]["tau_climb_s"], v["body"]["gravity_m_s2"])
    return NormalizedEncoder(CommandScale(**v["command_scale"]), climb, v["limits"]["tilt_max_rad"], float(sim.eta[2]),
                             thrust_climb=thrust_climb)


def measure(vehicle: str, scenario: str = "nominal", seed: int = 0) -> dict:
    profile = load_profile(vehicle)
    v = profile.values
    sim = Simulation(profile, load_scenario(scenario), seed, warmup_s=0.0)
    ap = sim.autopilot
    enc = encoder_of(profile, sim)
    climb = enc.climb
    if sim.dialect is PX4:   # its setpoints first, or OFFBOARD is refused
        ap.wire_target(enc.idle(), 0.0)
    ap.set_mode(sim.dialect.flown_mode, 0.0)
    ap.arm(0.0)
    law = Law(gains_for(profile, "ecpd"), np.random.default_rng(seed))
    est = PoseEstimator(load_estimator(profile=v))
    x0 = sim.vehicle.x
    plan = FlightPlan(by_name("hover"), np.array([x0[0], x0[1], x0[2], sim.eta[2]]), identify.EXCITATION_S + 1.0,
                      liftoff_ramp_m_s2=v["outer_loop"]["liftoff_climb_ramp_m_s2"])
    state = np.zeros(14)
    rows = []
    highest_before_track = -math.inf
    row = np.full(len(COLUMNS), math.nan)
    dt = sim.dt    # a control step per simulation step
    while True:
        t = sim.t
        for pose in sim.mocap.due(t):
            est.update(pose.capture_time_s, np.array([*pose.position, frames.euler_from_quat(pose.quaternion)[2]]))
        out, _age = est.output(t)
        plan.advance(t, out[0:3], out[4:7])
        phase = plan.phase(t)
        if phase not in ("takeoff", "settle", "track"):
            break
        if plan.on_ground:
            msg = enc.climb_level(plan.liftoff_climb(t, climb.up_m_s), out[6])
        else:
            state[0:8] = out
            cmd = law.step(state, plan.reference(t), dt)
            extra = identify.excitation(plan.trajectory_time(t)) if phase == TRACK else (0.0, 0.0, 0.0)
            msg = enc.encode(cmd.values, dt, extra, out[6])
        ap.wire_target(msg, t)   # read as the vehicle's autopilot reads it
        row[COL["t_plan"]], row[COL["t_traj"]], row[COL["phase"]] = t, plan.trajectory_time(t), PHASES.index(phase)
        row[COL["z_hat"]], row[COL["vz_hat"]] = out[2], out[6]
        row[[COL["phi_sent"], COL["theta_sent"], COL["climb_sent"]]] = enc.sent
        row[COL["phi_imu"]], row[COL["theta_imu"]] = sim.eta[0], sim.eta[1]
        rows.append(row.copy())
        if phase != "track":
            highest_before_track = max(highest_before_track, float(sim.vehicle.x[2]))
        sim.step()
    found = identify.analyse(np.array(rows), 1.0 / dt)
    found["takeoff_overshoot_m"] = highest_before_track - float(plan.first[2])
    return found


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.response_probe", description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default="arducopter_quad")
    ap.add_argument("--scenario", default="nominal")
    args = ap.parse_args(argv)
    got = measure(args.vehicle, args.scenario)
    measured = load_profile(args.vehicle).values.get("measured") or {}
    for key in ("lean_lag_s", "climb_lag_s", "liftoff_delay_s"):
        ref = measured.get(key)
        ratio = f"  ratio {got[key] / ref:.3f}" if ref else ""
        print(f"{key:16s} sitl {got[key]:.3f} s   real {ref if ref is not None else '-'}{ratio}")
    print(f"take-off overshoot {got['takeoff_overshoot_m']:.3f} m")
    for ch, f in got["fits"].items():
        print(f"  {ch:5s} gain {f['gain']:.3f} delay {f['delay_s']:.3f} s tau {f['tau_s']:.3f} s r2 {f['r2']:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
