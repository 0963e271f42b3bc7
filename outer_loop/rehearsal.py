"""Before outer-loop's loop clock starts: call every kernel its cycle can call once, on throwaway copies.

numba compiles (or loads from its cache) a kernel at its first call; one first
met inside the 500 Hz loop stalls it for tens of milliseconds to seconds. The
cycle (outer_loop.main.OuterLoop.fly) calls the estimator, the flight plan in
each phase, the law, the cycle's decision, the command encoding (the law's
command, the lift-off climb, the level failsafe, direct controls); this rehearses each on copies of the flight's own parts, so nothing the
flight keeps (the law's adapted memory, the encoder's yaw target, the plan)
is touched. Compilation follows types, not branches: one call of each with
the loop's argument types is enough. bridge.kernel_watch checks afterwards
that the loop compiled nothing.
"""
from __future__ import annotations

import numpy as np

from bridge.command_encoding import NonFiniteCommand, NormalizedEncoder, encode_direct
from outer_loop import identify
from outer_loop.cycle import TRACK, decide, pose_usable
from outer_loop.estimator import PoseEstimator
from outer_loop.flight_plan import FlightPlan
from outer_loop.laws import Law
from outer_loop.laws.common import STATE_SIZE


def rehearse(law: Law, estimator: PoseEstimator, plan: FlightPlan, encoder: NormalizedEncoder, direct_scale,
             rate_hz: float) -> None:
    """One pass through every phase of a copy of `plan`, flown by copies of the law, estimator and encoder.
    direct_scale: the vehicle's direct thrust/torque scale (None for a normalized law)."""
    dt = 1.0 / rate_hz
    law = Law(law.path, np.random.default_rng(0))
    est = PoseEstimator(estimator.params)
    plan = FlightPlan(plan.trajectory, plan.start_w, plan.duration_s, plan.settle_s, plan.hold_s)
    enc = NormalizedEncoder(encoder.scale, encoder.climb, encoder.tilt_max_rad)
    state = np.zeros(STATE_SIZE)
    for k in range(4):
        est.update(k * 0.01, np.array([0.0, 0.0, 0.001 * k, 0.0]))
    # Plan times through each phase: before the plan, the take-off (on the ground, then lifted), the settle,
    # the trajectory, the hold and the landing.
    end = plan.duration_s + plan.settle_s + plan.hold_s + 60.0
    for t in (-0.1, 0.0, 0.5, 1.0, 5.0, 10.0, end):
        estimate, age = est.output(0.05 + max(t, 0.0))
        pose_usable(age, 1.0)
        plan.advance(t, estimate[0:3], estimate[4:7])
        plan.advance(t, plan.first[0:3] if t > 0.5 else estimate[0:3], estimate[4:7])
        plan.phase(t)
        ref = plan.reference(t)
        plan.trajectory_time(t)
        _ = plan.on_ground, plan.takeoff_s, plan.track_start_s, plan.takeoff_failed
        enc.climb_level(plan.liftoff_climb(t, enc.climb.up_m_s))
        state[0:8] = estimate
        cmd = law.step(state, ref, dt)
        decide(TRACK, age, 0.2, 1.0, bool(cmd.valid), False, direct_scale is not None, True, -1, False, False,
               False, False)
        try:
            if direct_scale is None:
                enc.encode(cmd.values, dt, identify.excitation(max(t, 0.0)))
            else:
                encode_direct(cmd.values, direct_scale)
        except NonFiniteCommand:
            pass
        enc.level()
