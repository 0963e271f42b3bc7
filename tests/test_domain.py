"""tools.study.domain: the conditions' ranges come from the scenario and the profile, and the lead is read from
paired per-seed ratios (synthetic scores with a known answer; flying the points is the report's job)."""
from __future__ import annotations


import numpy as np
import pytest

from sitl.lift_limit import lift_ceiling_n
from sitl.scenario import load_scenario
from sitl.vehicle_profile import load_profile
from tools.study import domain


def test_each_condition_runs_from_the_lab_to_its_stated_end():
    dims = {d.key: d for d in domain.dimensions("lab")}
    lab, profile = load_scenario("lab"), load_profile("qball2")
    plant = lab.plant(profile)
    ceiling, _ = lift_ceiling_n(profile.embedded(), plant, through_climb_loop=True)
    lat = [p.value for p in dims["latency"].points]
    assert lat[0] == lab.mocap["latency_s"] and lat[-1] == pytest.approx(domain.LATENCY_MAX_S)
    heaviest = dims["mass"].points[-1].scenario
    assert heaviest.plant(profile).mass_kg * plant.gravity_m_s2 == pytest.approx(domain.LIFT_FRACTION * ceiling)
    loaded = dims["payload"].points[-1].scenario
    assert (plant.mass_kg + loaded.values["payload"]["added_mass_kg"]) * plant.gravity_m_s2 == \
        pytest.approx(domain.LIFT_FRACTION * ceiling)
    assert loaded.values["payload"]["time_s"] == domain.PAYLOAD_TIME_S
    speeds = [(p.value, p.experiment) for p in dims["speed"].points]
    assert (1.0, "lemniscate") in speeds and (1.5, "lemniscate@1.5x") in speeds


def test_the_lead_holds_where_every_paired_interval_lies_below_one(tmp_path):
    """GRNN at half every rival's error on every seed except at the last latency, where it ties ECPD: it leads
    clearly everywhere but there, in the rule's family, and at every point against the PID."""
    dims = domain.dimensions("lab")[:1]
    rng = np.random.default_rng(0)
    scores = {}
    for k, p in enumerate(dims[0].points):
        base = rng.uniform(0.05, 0.1, 6)
        for g in domain.SCHEMES:
            scores[(domain._point_key(p), g)] = base * (1.0 + 0.01 * rng.standard_normal(6))
        if k < len(dims[0].points) - 1:
            scores[(domain._point_key(p), domain.GRNN)] = 0.5 * base
        else:
            scores[(domain._point_key(p), domain.GRNN)] = 0.5 * base
            scores[(domain._point_key(p), "ecpd_rule")] = 0.5 * base * (1.0 + 0.05 * rng.standard_normal(6))
    lines = domain.report_lines(scores, dims, tmp_path, tmp_path, 6)
    rule = next(line for line in lines if line.startswith("- one tuning rule:"))
    assert "not at 80 ms" in rule and "leads clearly at 12 ms, 29 ms, 46 ms, 63 ms" in rule, rule
    pid = next(line for line in lines if line.startswith("- GRNN against the PID:"))
    assert "at every point" in pid
    assert (tmp_path / "domain_latency.png").exists()


def test_a_grnn_that_failed_a_seed_does_not_lead_and_a_rival_that_failed_every_seed_is_led():
    from tools.study.paired import compare

    good = np.array([0.05, 0.06, 0.07, 0.05, 0.06, 0.07])
    assert domain.leads(compare(0.5 * good, good))
    assert not domain.leads(compare(np.where(np.arange(6) == 0, np.inf, 0.5 * good), good))
    assert domain.leads(compare(good, np.full(6, np.inf)))
    assert not domain.leads(compare(good, good * (1.0 + 0.01 * np.arange(6) - 0.025)))
