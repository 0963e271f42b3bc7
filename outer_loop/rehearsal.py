"""Before outer-loop's loop clock starts: call every kernel its cycle calls once, on throwaway copies.

numba compiles (or loads from its cache) a kernel at its first call; one first
met inside the 500 Hz loop stalls it for tens of milliseconds to seconds. The
loop (outer_loop.main.OuterLoop.fly) calls the estimator and the cycle kernel
(outer_loop.cycle_step: the plan in each phase, the law, the decision, the
command encoding); this calls them on copies of the flight's own parts, with
the loop's argument types, so nothing the flight keeps (the law's adapted
memory, the encoder's yaw target, the plan) is touched. Compilation follows
types, not branches, but the copies are flown through every phase anyway,
so a kernel called only in one phase is met too. bridge.kernel_watch checks
afterwards that the loop compiled nothing.
"""
from __future__ import annotations

import numpy as np

from bridge.command_encoding import NormalizedEncoder
from outer_loop import identify
from outer_loop.cycle import NO_ALARM
from outer_loop.cycle_step import OUT_SIZE, cycle_step
from outer_loop.estimator import PoseEstimator
from outer_loop.flight_plan import FlightPlan
from outer_loop.laws import Law
from outer_loop.laws.common import STATE_SIZE
from outer_loop.laws.dispatch import slots


def rehearse(law: Law, estimator: PoseEstimator, plan: FlightPlan, encoder: NormalizedEncoder,
             enc_direct: np.ndarray, rate_hz: float) -> None:
    """One pass through every phase of a copy of `plan`, flown by copies of the law, estimator and encoder;
    enc_direct as the loop passes it (the vehicle's direct full scale)."""
    dt = 1.0 / rate_hz
    law = Law(law.path, np.random.default_rng(0))
    law_id, gains, memories = slots(law)
    est = PoseEstimator(estimator.params)
    plan = FlightPlan(plan.trajectory, plan.start_w, plan.duration_s, plan.settle_s, plan.hold_s,
                      liftoff_ramp_m_s2=plan.liftoff_ramp_m_s2)
    enc = NormalizedEncoder(encoder.scale, encoder.climb, encoder.tilt_max_rad)
    state, r12, cmd, values = np.zeros(STATE_SIZE), np.zeros(12), np.zeros(4), np.zeros(4)
    out = np.zeros(OUT_SIZE, dtype=np.int64)
    for k in range(4):
        est.update(k * 0.01, np.array([0.0, 0.0, 0.001 * k, 0.0]))
    end = plan.duration_s + plan.settle_s + plan.hold_s + 60.0
    for t in (-0.1, 0.0, 0.5, 1.0, 5.0, 10.0, end):   # before the plan, take-off, settle, track, hold, land
        estimate, age = est.output(0.05 + max(t, 0.0))
        state[0:8] = estimate
        if t > 0.5:   # the vehicle at the plan's first point: the take-off ends, the phases follow
            state[0:3] = plan.first[0:3]
        extra = np.array(identify.excitation(max(t, 0.0)))
        cycle_step(law_id, gains, memories, law.command_kind, plan.data, plan.trajectory, float(t), dt, dt, state,
                   float(age), 0.2, 1.0, False, True, -1, False, NO_ALARM, False, False,
                   enc.scale_array, enc_direct, enc.yaw, extra, r12, cmd, values, enc.fields, enc.asked, out)
        plan.trajectory_time(t)
