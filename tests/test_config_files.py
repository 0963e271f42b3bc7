"""Profile, scenario and gain files: strict validation, naming the file and the key."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from bridge.config import ConfigError
from outer_loop.estimator import DEFAULT_FILE as ESTIMATOR_FILE
from outer_loop.estimator import load_estimator
from outer_loop.laws import GAINS_DIR, Law
from sitl.scenario import SCENARIOS_DIR, load_scenario
from sitl.vehicle_profile import VEHICLES_DIR, load_profile

PROFILE = VEHICLES_DIR / "qball2.toml"
SCENARIO = SCENARIOS_DIR / "lab.toml"
GAINS = GAINS_DIR / "grnn_paper.toml"

LOADERS = {
    "profile": (PROFILE, load_profile, "body.mass_kg", r"^mass_kg = .*$", "mass_kg"),
    "scenario": (SCENARIO, load_scenario, "mocap.rate_hz", r"^rate_hz = .*$", "rate_hz"),
    "gains": (GAINS, lambda p: Law(p, np.random.default_rng(0)), "b3", r"^b3 = .*$", "b3"),
    "estimator": (ESTIMATOR_FILE, load_estimator, "accel_psd", r"^accel_psd = .*$", "accel_psd"),
}


def variant(tmp_path: Path, src: Path, pattern: str, replacement: str) -> Path:
    text = src.read_text()
    new, n = re.subn(pattern, replacement, text, count=1, flags=re.M)
    assert n == 1, pattern
    out = tmp_path / src.name
    out.write_text(new)
    return out


@pytest.mark.parametrize("kind", LOADERS)
def test_shipped_files_load(kind):
    src, loader, *_ = LOADERS[kind]
    loader(src)


@pytest.mark.parametrize("kind", LOADERS)
def test_unknown_key_names_file_and_key(tmp_path, kind):
    src, loader, dotted, pattern, key = LOADERS[kind]
    path = variant(tmp_path, src, pattern, lambda m: m.group(0) + f"\n{key}_typo = 1.0")
    with pytest.raises(ConfigError, match=rf"{re.escape(str(path))}: unknown key .*{key}_typo"):
        loader(path)


@pytest.mark.parametrize("kind", LOADERS)
def test_missing_key_names_file_and_key(tmp_path, kind):
    src, loader, dotted, pattern, key = LOADERS[kind]
    path = variant(tmp_path, src, pattern, "")
    with pytest.raises(ConfigError, match=rf"{re.escape(str(path))}: missing key {re.escape(dotted)}"):
        loader(path)


@pytest.mark.parametrize("kind", LOADERS)
@pytest.mark.parametrize("bad", ["nan", "-1.0e9", "inf", '"fast"', "true"])
def test_bad_value_names_file_and_key(tmp_path, kind, bad):
    src, loader, dotted, pattern, key = LOADERS[kind]
    value = f"[{bad}, 1.0, 1.0, 1.0]" if kind == "estimator" else bad
    path = variant(tmp_path, src, pattern, f"{key} = {value}")
    with pytest.raises(ConfigError, match=rf"{re.escape(str(path))}: {re.escape(dotted)}"):
        loader(path)


def test_vector_of_wrong_length(tmp_path):
    path = variant(tmp_path, PROFILE, r"^inertia_kg_m2 = .*$", "inertia_kg_m2 = [0.03, 0.03]")
    with pytest.raises(ConfigError, match=r"body.inertia_kg_m2 must be a list of 3 numbers"):
        load_profile(path)


def test_missing_and_unparsable_files(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_scenario(tmp_path / "nope.toml")
    bad = tmp_path / "broken.toml"
    bad.write_text("mass_kg = = 3\n")
    with pytest.raises(ConfigError, match="broken.toml: not valid TOML"):
        load_profile(bad)


def test_gain_file_for_an_unknown_law(tmp_path):
    path = variant(tmp_path, GAINS, r'^law = .*$', 'law = "lqr"')
    with pytest.raises(ConfigError, match=r"law = 'lqr' is not one of"):
        Law(path, np.random.default_rng(0))


def test_every_shipped_file_is_valid():
    for p in VEHICLES_DIR.glob("*.toml"):
        load_profile(p)
    for p in SCENARIOS_DIR.glob("*.toml"):
        load_scenario(p)
    for p in GAINS_DIR.glob("*.toml"):
        Law(p, np.random.default_rng(0))


def test_profile_scale_reproduces_the_papers_k_u():
    # (21) with (66): K_u = diag(15.812, 15.812, 10.6, 2.38)
    assert np.allclose(load_profile("qball2").reduced_model_gain(), [15.812, 15.812, 10.6, 2.38], rtol=1e-6)


def test_rotors_too_weak_to_hover(tmp_path):
    path = variant(tmp_path, PROFILE, r"^force_max_n = .*$", "force_max_n = 4.0")
    with pytest.raises(ConfigError, match=r"rotors.force_max_n: four rotors cannot lift the mass"):
        load_profile(path)


def test_scenario_variant_changes_one_field_and_is_checked():
    lab = load_scenario("lab")
    heavier = lab.with_changes({"plant.mass_scale": 1.08})
    assert heavier.values["plant"]["mass_scale"] == 1.08
    assert heavier.values["mocap"] == lab.values["mocap"]
    assert lab.values["plant"]["mass_scale"] == 1.04          # the original is untouched
    assert heavier.name == "lab[plant.mass_scale=1.08]"
    assert heavier.with_changes({"bias.torque_nm": [0.0, 0.0, 0.001]}).values["bias"]["torque_nm"] == (0.0, 0.0, 0.001)
    with pytest.raises(ConfigError, match="no scenario key plant.mass"):
        lab.with_changes({"plant.mass": 1.0})
    with pytest.raises(ConfigError, match=r"plant.mass_scale = 9.0 is outside"):
        lab.with_changes({"plant.mass_scale": 9.0})
    with pytest.raises(ConfigError, match="bias.torque_nm must be a list of 3"):
        lab.with_changes({"bias.torque_nm": [0.0, 0.0]})
