"""A log that cannot be written never stops a flying program (issue 27): /dev/full stands for a full disk (every
write fails with ENOSPC). Before arming it is a one-line refusal; in flight the log is dropped, said once and
counted, and the flight goes on to its landing. In lockstep (tools.flights.lockstep)."""
from __future__ import annotations

import json
import os

import pytest

from outer_loop.flight_log import read_log
from tools.flights.lockstep import LockstepFlight

FULL = "/dev/full"
pytestmark = pytest.mark.skipif(not os.path.exists(FULL), reason="needs /dev/full (Linux)")


def _hover(tmp_path, sitl_extra=(), outer_extra=()):
    report = tmp_path / "outer.json"
    flight = LockstepFlight(("--warmup", "0.5", "--report", str(tmp_path / "sitl.json"), *sitl_extra),
                            ("--scheme", "ecpd", "--trajectory", "hover", "--duration", "6", "--settle", "0.5",
                             "--log", str(tmp_path / "outer.qblog"), "--report", str(report), *outer_extra))
    return flight, report


def test_outer_loop_on_a_full_device_refuses_in_one_line_before_arming(tmp_path):
    flight, report = _hover(tmp_path)
    flight.outer_args.log = FULL
    r = flight.fly()
    assert r["returncode"] == 2 and "Traceback" not in r["stderr"], r["stderr"]
    assert "cannot write the log /dev/full" in r["stderr"]
    assert not flight.sitl.sim.autopilot.armed


def test_a_log_that_fails_in_flight_stops_the_log_not_the_flight(tmp_path):
    flight, report = _hover(tmp_path)

    def fill_the_disk():   # from here on every record's write fails with ENOSPC
        fd = os.open(FULL, os.O_WRONLY)
        os.dup2(fd, flight.outer.log.fd)
        os.close(fd)

    flight.when(lambda: flight.phase() == "track", fill_the_disk)
    r = flight.fly()
    assert r["returncode"] == 0, r["stderr"]
    assert "landed and disarmed" in r["stdout"]
    assert r["stderr"].count("log write failed") == 1 and "Traceback" not in r["stderr"]
    rep = json.loads(report.read_text())
    assert rep["log"]["failed"] and rep["log"]["dropped"] > 1000
    assert rep["failsafe_events"] == {"planned_land": 1}


def test_sitls_tlog_on_a_full_device_is_dropped_and_the_vehicle_flies_on(tmp_path):
    flight, report = _hover(tmp_path, ("--tlog", FULL))
    r = flight.fly()
    status = flight.stop_sitl()
    assert r["returncode"] == 0, r["stderr"]
    assert json.loads(report.read_text())["failsafe_events"] == {"planned_land": 1}
    assert status["write_failures"]["tlog"].startswith("tlog dropped")
    assert status["links"]["tlog"]["dropped"] > 1000
    _, rows = read_log(r["log"])
    assert len(rows) > 1000
