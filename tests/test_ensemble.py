"""The plant ensemble (sitl.ensemble): draws as data, reproducible, split, within their ranges; bad files named;
a draw flies, and `experiment --ensemble` flies the split it is asked for."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from bridge.config import ConfigError
from sitl.ensemble import load_ensemble
from sitl.vehicle_profile import load_profile
from tests.sitl_harness import ROOT

PROFILE = load_profile("qball2")


def test_draws_repeat_and_the_test_split_never_repeats_a_training_draw():
    e = load_ensemble("lab")
    train, test = e.draws(PROFILE, "train", 30), e.draws(PROFILE, "test", 30)
    assert [d.values for d in train] == [d.values for d in load_ensemble("lab").draws(PROFILE, "train", 30)]
    assert not {tuple(d.values.values()) for d in train} & {tuple(d.values.values()) for d in test}
    assert len({d.seed for d in train + test}) == 60
    for d in train + test:
        for r in e.ranges:
            assert r.low <= d.values[r.name] <= r.high, (r.name, d.values[r.name])


def test_each_range_lands_on_its_scenario_keys():
    e = load_ensemble("lab")
    d = e.draw(PROFILE, "test", 3)
    v, base, sc = d.values, e.base.values, d.scenario.values
    assert sc["mocap"]["position_noise_m"] == v["mocap_noise"] and sc["plant"]["mass_scale"] == v["mass_mismatch"]
    assert sc["plant"]["rotor_bandwidth_scale"] == v["rotor_bandwidth"]
    assert np.allclose(sc["wind"]["gust_sigma_m_s"], np.array(base["wind"]["gust_sigma_m_s"]) * v["gusts"])
    assert sc["imu"]["gyro_noise_rad_s"] == pytest.approx(base["imu"]["gyro_noise_rad_s"] * v["imu_noise"])
    # the centre-of-mass offset: |(tau_x, tau_y)| = offset x weight of this draw's plant; the yaw torque stays
    weight = d.scenario.plant(PROFILE).mass_kg * PROFILE.values["body"]["gravity_m_s2"]
    tau = sc["bias"]["torque_nm"]
    assert math.hypot(tau[0], tau[1]) == pytest.approx(v["com_offset"] * weight)
    assert tau[2] == base["bias"]["torque_nm"][2]
    assert d.scenario.name == "lab[lab test 3]"


@pytest.mark.parametrize("change, message", [
    ('keys = ["mocap.nope"]', "ranges.r.keys: mocap.nope is no key of scenario lab"),
    ("low = 2.0", "ranges.r: low 2.0 must be below high"),
    ("high = 5.0", "ranges.r = 5.0"),                      # beyond the scenario schema's latency limit
    ('mode = "sideways"', "ranges.r.mode"),
    ('distribution = "log_uniform"\nlow = 0.0', "log_uniform range needs low > 0"),
    ("extra = 1", "unknown key ranges.r.extra"),
])
def test_a_bad_ensemble_file_names_the_range_and_the_key(tmp_path, change, message):
    fields = {"description": '"d"', "keys": '["mocap.latency_s"]', "mode": '"value"',
              "distribution": '"uniform"', "low": "0.01", "high": "0.03"}
    for line in change.split("\n"):
        k, _, val = line.partition(" = ")
        fields[k] = val
    path = tmp_path / "bad.toml"
    path.write_text('description = "x"\nscenario = "lab"\nseed = 1\n[ranges.r]\n'
                    + "".join(f"{k} = {v}\n" for k, v in fields.items()))
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        load_ensemble(path)


def test_experiment_flies_the_ensembles_split_and_counts_its_failures(tmp_path):
    p = subprocess.run([sys.executable, "-m", "tools.study.experiment", "--ensemble", "lab", "--split", "train",
                        "--draws", "2", "--gains", "ecpd_paper", "--experiments", "lemniscate", "--duration", "12",
                        "--workers", "1", "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    assert "scenario ensemble lab, train draws 0-1" in p.stdout and "over 2 draws" in p.stdout
    import json
    rows = json.loads((tmp_path / "results.json").read_text())
    e = load_ensemble("lab")
    assert [r["seed"] for r in rows] == [d.seed for d in e.draws(PROFILE, "train", 2)]
    assert [r["scenario"] for r in rows] == ["lab[lab train 0]", "lab[lab train 1]"]


def test_a_bounded_flight_off_its_track_is_a_failed_flight_with_its_score_kept():
    from tools.study.experiment import summarize
    from tools.flights.metrics import LOST_TRACK_POS_RMS_M, lost_track

    def row(pos):
        return {"experiment": "lemniscate", "scheme": "ECPD", "diverged": False, "pose_lost": False,
                "takeoff_failed": False, "lost_track": lost_track(pos),
                **{k: pos for k in ("x", "y", "z", "psi_deg", "pos", "F", "tau_x", "tau_y", "tau_z")}}
    cell = summarize([row(0.03), row(2 * LOST_TRACK_POS_RMS_M), row(0.04)])[("lemniscate", "ECPD")]
    assert cell["failed"] == cell["lost_track"] == 1 and cell["diverged"] == 0
    assert math.isclose(cell["pos"][0], (0.03 + 0.5 + 0.04) / 3)   # the score stays in the mean
    assert not lost_track(math.inf) and not lost_track(LOST_TRACK_POS_RMS_M)


def test_the_corners_are_every_end_of_the_ranges_asked_for_and_only_the_worse_end_of_a_monotone_one():
    e = load_ensemble("lab")
    corners = e.corners(keys=("mocap.latency_s", "plant."), worse_high=("mocap.latency_s",))
    got = sorted((c.values["mocap"]["latency_s"], c.values["plant"]["rotor_bandwidth_scale"],
                  c.values["plant"]["mass_scale"]) for c in corners)
    r = {x.name: x for x in e.ranges}
    lat, rot, mass = r["mocap_latency"], r["rotor_bandwidth"], r["mass_mismatch"]
    assert got == sorted((lat.high, a, b) for a in (rot.low, rot.high) for b in (mass.low, mass.high))
    # the rest of the scenario is the base's
    assert all(c.values["mocap"]["position_noise_m"] == e.base.values["mocap"]["position_noise_m"] for c in corners)
    assert e.corners(keys=("no.such",), worse_high=()) == [e.base]
