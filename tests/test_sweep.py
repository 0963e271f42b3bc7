"""tools.study.sweep run as a user runs it: the robustness map's flights, its figure and its resumption."""
from __future__ import annotations

import subprocess
import sys


def test_sweep_writes_maps_and_resumes_from_its_results(tmp_path):
    args = [sys.executable, "-m", "tools.study.sweep", "--schemes", "ecpd_paper", "--experiments", "circle",
            "--x", "mocap.latency_s=0,0.1", "--y", "mocap.loss=0,0.2", "--seeds", "1", "--workers", "1", "--out", str(tmp_path)]
    p = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "4 flights to fly" in p.stderr
    rows = (tmp_path / "results.jsonl").read_text().splitlines()
    assert len(rows) == 4
    assert (tmp_path / "sweep_circle.png").read_bytes()[:4] == b"\x89PNG"
    assert "predicted delay margin" in p.stdout and "RMS doubles at" in p.stdout
    again = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "0 flights to fly (4 already" in again.stderr
