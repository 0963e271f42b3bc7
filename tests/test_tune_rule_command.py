"""tools.study.tune_rule end to end, as a user runs it (a file of its own: the suite's longest single test)."""
from __future__ import annotations


def test_the_command_in_a_tuned_files_source_writes_the_same_file_again(tmp_path):
    """End to end on a small rule (one training draw, one experiment, no corner floor, a budget of 2 + 2): the file
    tools.study.tune_rule writes names the command that made it and its point in the box, and that command makes it
    again, byte for byte."""
    import re
    import shlex
    import subprocess
    import sys

    from tests.sitl_harness import ROOT

    rule = (ROOT / "tools" / "study" / "tuning.toml").read_text()
    rule = re.sub(r"^draws = .*$", "draws = 1", rule, flags=re.M)
    rule = re.sub(r'^experiments = .*$', 'experiments = ["lemniscate"]', rule, flags=re.M)
    # without it ECPD's first Sobol points are all infeasible and the winner is the base, not a point of the box
    rule = re.sub(r"^corner_min_delay_margin_ms = .*$", "corner_min_delay_margin_ms = 0.0", rule, flags=re.M)
    (tmp_path / "small.toml").write_text(rule)

    def run(args):
        p = subprocess.run([sys.executable, "-m", "tools.study.tune_rule", *args], cwd=ROOT, capture_output=True,
                           text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        return p.stdout

    run(["--rule", str(tmp_path / "small.toml"), "--schemes", "ecpd", "--budget", "2", "--refine", "2", "--cache", "",
         "--workers", "1", "--out-dir", str(tmp_path / "a")])
    first = (tmp_path / "a" / "ecpd_rule.toml").read_text()
    assert "the point u = [" in first
    command = re.search(r"Found by `python -m tools\.study\.tune_rule ([^`]*)`", first).group(1)
    again = [str(tmp_path / "b") if a == str(tmp_path / "a") else a for a in shlex.split(command)]
    run(again)
    assert (tmp_path / "b" / "ecpd_rule.toml").read_text() == first.replace(str(tmp_path / "a"), str(tmp_path / "b"))
