"""The circle's lockstep flight (GRNN, as tests/test_live_flight.py flies the lemniscate): it lands, disarms and
scores within 5 % of its batch flight on every axis. A file of its own so that a second worker flies it.
It flies with its live view on (outer-loop --foxglove): the view's helper gets its records, and the flight is
the one it would be without."""
from __future__ import annotations

import json

from tests.live_harness import fly, lands_disarms_and_matches_the_batch_run


def test_live_grnn_on_the_circle_lands_disarms_and_matches_the_batch_run_on_every_axis(tmp_path):
    r = fly(tmp_path, "grnn", "circle", extra_outer=("--foxglove", "0"))
    lands_disarms_and_matches_the_batch_run(r, "grnn", tmp_path, "circle")
    assert "live view for Foxglove on ws://127.0.0.1:" in r["stderr"]
    view = json.loads((tmp_path / "grnn-circle.json").read_text())["live_view"]
    assert view["sent"] > 100 and view["offered"] == view["sent"] + view["dropped_full"] and not view["dropped_dead"]
