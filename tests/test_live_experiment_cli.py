"""live-experiment as a user runs it: any duration its flag accepts ends in a table or a one-line reason."""
from __future__ import annotations

import re

from tools.flights.live_experiment import main, score_window


def test_a_12_s_flight_is_scored_over_its_last_two_thirds(tmp_path, capsys):
    """And the run keeps what a user looks at afterwards in a folder of its own, and says where it got to as
    it flies (on a pipe: one line per phase, in the order flown)."""
    code = main(["--scheme", "ecpd", "--trajectory", "lemniscate", "--duration", "12", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    out = captured.out
    assert code == 0, out
    assert "RMS over 4-12 s" in out
    (run,) = tmp_path.iterdir()
    assert run.name.endswith("-ecpd-lemniscate") and f"run folder {run}" in out
    for name in ("sitl.tlog", "outer-ecpd-lemniscate.qblog", "outer-ecpd-lemniscate.mcap", "live_lemniscate.png"):
        assert (run / name).stat().st_size > 1000, name
    # one clock, one name: the table's trajectory zero is the one sitl's log gives
    ours = float(re.search(r"the trajectory at ([0-9.]+) s", out).group(1))
    sitls = float(re.search(r"trajectory's zero, t_sim ([0-9.]+) s", (run / "sitl-ecpd-lemniscate.log").read_text()).group(1))
    assert abs(ours - sitls) < 0.01
    phases = re.findall(r"^live-experiment: \[\s*[0-9.]+ s\] (\S+)", captured.err, re.M)
    flown = [p for p in ("connecting", "take-off", "settle", "tracking", "hold", "landing", "landed") if p in phases]
    assert phases[0] == "connecting" and phases[-1] == "landed" and flown == [p for p in phases if p in flown]
    assert {"take-off", "tracking", "landing"} <= set(phases), captured.err
    rows = {m.group(1): (float(m.group(2)), float(m.group(3))) for m in
            re.finditer(r"^(x~|y~|z~) \[m\]\s+(\S+)\s+(\S+)", out, re.M)}
    assert set(rows) == {"x~", "y~", "z~"}
    # both flights scored over the same window; how close a real-time flight comes to its batch twin depends on
    # the host's load (tools.bench.bench_live_vs_batch measures it; the lockstep tests check it on a simulated clock)
    for live, batch in rows.values():
        assert live > 0.0 and batch > 0.0


def test_the_window_follows_the_duration():
    assert score_window(35.0) == (10.0, 35.0)
    assert score_window(60.0) == (10.0, 35.0)
    assert score_window(20.0) == (10.0, 20.0)
    assert score_window(12.0) == (4.0, 12.0)
