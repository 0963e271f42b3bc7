"""The circle's lockstep flight (GRNN, as tests/test_live_flight.py flies the lemniscate): it lands, disarms and
scores within 5 % of its batch flight on every axis. A file of its own so that a second worker flies it."""
from __future__ import annotations

from tests.live_harness import fly, lands_disarms_and_matches_the_batch_run


def test_live_grnn_on_the_circle_lands_disarms_and_matches_the_batch_run_on_every_axis(tmp_path):
    lands_disarms_and_matches_the_batch_run(fly(tmp_path, "grnn", "circle"), "grnn", tmp_path, "circle")
