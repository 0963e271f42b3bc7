"""Every law in the registry keeps the contract (outer_loop.laws.contract): one spec, its gains declared once,
its default set loadable and flyable, its linearization shaped for its command kind."""
from __future__ import annotations

import importlib

import numpy as np
import pytest

from bridge.config import ConfigError, load_toml
from outer_loop.laws import DIRECT, LAWS, NORMALIZED, Law, NotFlownHere, default_gain_sets, gains_for, gains_path
from tests.sitl_harness import ROOT
from outer_loop.laws.common import STATE_SIZE
from outer_loop.laws.dispatch import law_step, slots
from sitl.vehicle_profile import load_profile


@pytest.mark.parametrize("name", sorted(LAWS))
def test_each_spec_declares_its_gains_once_and_its_default_set_flies(name):
    spec = LAWS[name]
    assert spec.name == name and spec.command_kind in (NORMALIZED, DIRECT)
    # the record the kernel reads is the declaration's, importable where numba's cache will look for it
    record = spec.gains.record
    assert getattr(importlib.import_module(record.__module__), record.__name__) is record
    assert record._fields == tuple(f for g in spec.gains.gains for f in g.record_fields())
    # the default set: every declared key, nothing else; it loads as this law
    table = load_toml(gains_path(spec.default_gains))
    assert set(table) == set(spec.gains.schema) and table["law"] == name
    law = Law(spec.default_gains, np.random.default_rng(3))
    assert law.spec is spec and isinstance(law.gains, record)
    # built from its values instead of the file: the same record, the same memory for the same seed
    again = Law(dict(table), np.random.default_rng(3))
    for a, b in zip(law.gains, again.gains, strict=True):
        assert np.array_equal(a, b)
    for a, b in zip(law.memory, again.memory, strict=True):
        assert np.array_equal(a, b)
    # the kernel, through the object and through the batch loop's dispatch, on the reference at rest
    state, ref = np.zeros(STATE_SIZE), np.zeros(12)
    cmd = law.step(state, ref, 0.002)
    assert cmd.valid and cmd.kind == spec.command_kind and np.all(np.isfinite(cmd.values))
    out = np.zeros(4)
    assert law_step(*slots(again), state, ref, 0.002, out) and np.allclose(out, cmd.values)
    # a non-finite input is never flown
    state[0] = np.nan
    assert not law.step(state, ref, 0.002).valid


@pytest.mark.parametrize("name", sorted(LAWS))
def test_each_linearization_has_the_axes_its_command_kind_needs(name):
    spec = LAWS[name]
    lin = spec.linearization(Law(spec.default_gains, np.random.default_rng(0)).values)
    if spec.command_kind == NORMALIZED:
        assert set(lin.axes) == {"x", "y", "z", "psi"} and lin.attitude == ()
    else:
        assert set(lin.axes) == {"x", "y", "z"} and len(lin.attitude) == 3
    for models in lin.axes.values():
        assert models and all(np.all(np.isfinite(m.num)) and np.all(np.isfinite(m.den)) for m in models)


def test_a_gain_out_of_its_declared_range_is_refused_from_a_file_or_from_values(tmp_path):
    table = load_toml(gains_path("ecpd_paper"))
    bad = dict(table, k_p=[-1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ConfigError, match="k_p"):
        Law(bad, np.random.default_rng(0))
    with pytest.raises(ConfigError, match="not one of"):
        Law(dict(table, law="lqr"), np.random.default_rng(0))


def test_the_paper_vehicle_flies_each_laws_default_set():
    """The QBall profile names no law (law_defaults): every registered scheme flies its registry default
    there, so a law added to outer_loop/laws flies the QBall without a line elsewhere."""
    profile = load_profile("qball2")
    assert profile.values["outer_loop"]["gains"] == {} and profile.values["outer_loop"]["law_defaults"]
    assert {name: gains_for(profile, name) for name in LAWS} == {n: s.default_gains for n, s in LAWS.items()}
    assert default_gain_sets() == [LAWS[n].default_gains for n in ("ecpd", "amrc", "annc", "grnn")]


def test_another_vehicle_flies_only_the_sets_its_profile_names():
    profile = load_profile("arducopter_quad")
    assert gains_for(profile, "ecpd") == "ecpd_arducopter" and gains_for(profile, "grnn") == "grnn_arducopter"
    for scheme in ("amrc", "annc", "amrc_embedded", "annc_embedded"):   # not named, no law defaults: refused
        with pytest.raises(NotFlownHere, match="SET_ACTUATOR_CONTROL_TARGET"):
            gains_for(profile, scheme)


def test_a_profile_naming_a_law_no_one_registered_is_refused(tmp_path):
    text = (ROOT / "bridge" / "vehicles" / "qball2.toml").read_text().replace(
        "\n[outer_loop.gains]\n", '\n[outer_loop.gains]\nlqr = "lqr_paper"\n')
    (tmp_path / "v.toml").write_text(text)
    with pytest.raises(NotFlownHere, match="lqr: no such law"):
        gains_for(load_profile(tmp_path / "v.toml"), "ecpd")


def test_a_scheme_the_paper_did_not_fly_gets_no_paper_column_and_no_bracketed_p_imp():
    """The like-for-like schemes have no column in the paper's tables: the experiment's table prints theirs
    beside the paper's four without inventing one."""
    from tools.study.experiment import SUMMARY_KEYS, Scheme, format_table, summarize

    schemes = [Scheme("ecpd", "ecpd_paper", "ecpd_paper"), Scheme("amrc_embedded", "amrc_embedded_paper",
                                                                  "amrc_embedded_paper")]
    rows = [{"experiment": "lemniscate", "scheme": s.label, "diverged": False, "pose_lost": False,
             "takeoff_failed": False, **{k: 0.01 * (i + 1) for k in SUMMARY_KEYS}} for i, s in enumerate(schemes)]
    table = format_table(summarize(rows), schemes, "lemniscate", "lab")
    head = table.splitlines()[1]
    assert "paper ECPD" in head and "paper AMRC_EMBEDDED" not in head
    p_imp = next(line for line in table.splitlines() if line.startswith("  AMRC_EMBEDDED:amrc_embedded_paper"))
    assert "(" not in p_imp and "-100.0" in p_imp    # twice ECPD's error: -100 %, no paper figure beside it


def test_a_table_cell_says_what_happened_to_a_flight_without_a_score():
    """A run that never took off, lost its pose or diverged is named in its cells (not 'diverged' for all,
    nor a 'nan' P_imp%); one that stayed bounded off its trajectory keeps its score, marked."""
    import math

    from tools.study.experiment import SUMMARY_KEYS, Scheme, format_table, summarize

    schemes = [Scheme("ecpd", "ecpd_paper", "ecpd_paper"), Scheme("grnn", "grnn_stable", "grnn_stable"),
               Scheme("annc", "annc_paper", "annc_paper"), Scheme("amrc", "amrc_paper", "amrc_paper")]
    fail = {"takeoff_failed": False, "pose_lost": False, "diverged": False}

    def row(s, scores, **how):
        return {"experiment": "circle", "scheme": s.label, **fail, **how, **{k: scores for k in SUMMARY_KEYS}}

    rows = [row(schemes[0], math.inf, takeoff_failed=True), row(schemes[1], 0.3, lost_track=True),
            row(schemes[2], math.inf, pose_lost=True), row(schemes[3], math.inf, touched_floor=True)]
    table = format_table(summarize(rows), schemes, "circle", "lab")
    x_row = next(line for line in table.splitlines() if line.startswith("x~"))
    assert "never took off" in x_row and "lost the pose" in x_row and "touched the floor" in x_row
    assert "0.3000 (lost the track)" in x_row
    assert "diverged" not in x_row
    p_imp = "\n".join(line for line in table.splitlines() if line.startswith("  GRNN") or line.startswith("  ANNC"))
    assert "nan" not in p_imp and "n/a" in p_imp   # the baseline never took off: no improvement to state
