"""One flight result for every runner, one status vocabulary, one scoring function.

The batch loop (tools.flights.batch_flight), the lockstep pair (tools.flights.lockstep) and the live
processes (tools.flights.live_experiment) each record a flight their own way; `Flight` is what they record
said once: the truth flown and the reference on the trajectory's own clock, the outer loop's commands, the
failsafes taken, the timing, the files. `Flight.scores()` is tools.flights.metrics.tracking_scores, the
one scoring function, over any window.

Statuses, and the outer loop's exit code each stands for (outer_loop.cycle, docs/PROGRAMS.md):

| status | what happened | exit |
|---|---|---|
| flown | the plan ran to its end and landed | 0 |
| pose_lost | the LAND failsafe took over (the pose was lost) | 0 |
| takeoff_failed | the vehicle never reached the trajectory's start; the plan landed it | 0 |
| stopped | SIGINT/SIGTERM: landed | 0 |
| diverged | batch only: a position error over 10 m (or a non-finite state); the live programs have no such detector, and a flight out of control ends as failed_after_arming | 8 |
| refused | refused before arming | 2 |
| vehicle_lost | the vehicle's heartbeat or link gone | 3 |
| no_poses | no poses at all before arming | 4 |
| mode_taken | someone else took the vehicle out of the guided mode | 5 |
| disarmed | someone else disarmed it | 6 |
| param_changed | a parameter the encoding or a failsafe depends on changed; landed | 7 |
| foreign_command | the autopilot flew a target this outer loop did not send; landed | 9 |
| floor_contact | on the floor after the take-off, the reference above it; landed | 10 |
| failed_after_arming | an unexpected error after arming; level and LAND sent | 8 |
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from outer_loop.cycle import (EXIT_DISARMED, EXIT_FAILED_AFTER_ARMING, EXIT_FLOOR_CONTACT, EXIT_FLOWN,
                              EXIT_FOREIGN_COMMAND, EXIT_MODE_TAKEN, EXIT_NO_POSES, EXIT_PARAM_CHANGED, EXIT_REFUSED,
                              EXIT_VEHICLE_LOST)
from outer_loop.flight_log import COL as QCOL, FAILSAFES, PHASES, read_log
from outer_loop.references import by_name
from tools.flights.metrics import WINDOW_S, tracking_scores

EXIT_OF_STATUS = {"flown": EXIT_FLOWN, "pose_lost": EXIT_FLOWN, "takeoff_failed": EXIT_FLOWN, "stopped": EXIT_FLOWN,
                  "diverged": EXIT_FAILED_AFTER_ARMING, "refused": EXIT_REFUSED, "vehicle_lost": EXIT_VEHICLE_LOST,
                  "no_poses": EXIT_NO_POSES, "mode_taken": EXIT_MODE_TAKEN, "disarmed": EXIT_DISARMED,
                  "param_changed": EXIT_PARAM_CHANGED, "failed_after_arming": EXIT_FAILED_AFTER_ARMING,
                  "foreign_command": EXIT_FOREIGN_COMMAND, "floor_contact": EXIT_FLOOR_CONTACT}
STATUSES = tuple(EXIT_OF_STATUS)
# A process's non-zero exit code -> its status (diverged is the batch's alone and shares 8).
_STATUS_OF_EXIT = {code: status for status, code in EXIT_OF_STATUS.items() if code and status != "diverged"}


@dataclass
class Flight:
    """A flight as any runner flew it (`how`: batch, lockstep, live). Arrays are on the trajectory's clock:
    `t` [s] (negative before it starts), `truth` and `reference` (n, 4): x, y, z [m], psi [rad] in W;
    `commands` (m, 5): the trajectory time and the outer loop's four command values (u, or F and tau).
    `failsafes`: the outer loop's cycles under each failsafe (a batch flight ends at its first LAND cycle)."""

    how: str
    scheme: str
    gain_set: str
    trajectory: str
    status: str
    t: np.ndarray
    truth: np.ndarray
    reference: np.ndarray
    commands: np.ndarray
    failsafes: dict[str, int] = field(default_factory=dict)
    timing: dict = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        if self.status not in EXIT_OF_STATUS:
            raise ValueError(f"status {self.status!r}: not one of {STATUSES}")

    @property
    def exit_code(self) -> int:
        """The outer loop's exit code for this status."""
        return EXIT_OF_STATUS[self.status]

    def scores(self, window: tuple[float, float] = WINDOW_S) -> dict[str, float]:
        """RMS of x~, y~, z~ [m], psi~ [deg] and pos~ [m] over the window of trajectory time (inf for a flight
        that diverged, lost its pose, came down on the floor or never took off)."""
        if self.status in ("diverged", "pose_lost", "takeoff_failed", "floor_contact"):
            return {k: math.inf for k in ("x", "y", "z", "psi_deg", "pos")}
        return tracking_scores(self.t, self.truth, self.reference, window)


def of_batch(result) -> Flight:
    """A tools.flights.batch_flight.FlightResult as a Flight."""
    from tools.flights.batch_flight import COL, DIVERGED, FLOOR_CONTACT_LANDED, POSE_LOST, TAKEOFF_FAILED

    log = result.log
    status = {DIVERGED: "diverged", POSE_LOST: "pose_lost", TAKEOFF_FAILED: "takeoff_failed",
              FLOOR_CONTACT_LANDED: "floor_contact"}.get(result.status, "flown")
    stale = result.counters["stale_pose_cycles"]
    failsafes = {"stale_pose": stale} if stale else {}
    if status != "diverged":   # how the flight ended: the LAND of the lost pose, of the floor contact, or the plan's
        failsafes[{"pose_lost": "pose_lost", "floor_contact": "floor_contact"}.get(status, "planned_land")] = 1
    t = log[:, COL["t"]]
    return Flight("batch", result.law_name, result.gain_set, result.setup.reference.name, status, t,
                  log[:, [COL[a] for a in ("x", "y", "z", "psi")]], log[:, [COL[a] for a in ("x_d", "y_d", "z_d",
                                                                                            "psi_d")]],
                  np.column_stack([t, log[:, [COL[f"u{k}"] for k in range(4)]]]), failsafes,
                  {"steps": result.steps, **result.counters})


def of_process(r: dict, how: str, scheme: str, trajectory: str) -> Flight:
    """A lockstep or live flight (the dict tools.flights.lockstep.fly and live_experiment.fly_live return: the
    outer loop's exit code, its log, the truth poses sitl published) as a Flight. The truth's trajectory time
    comes from the log's realtime -> trajectory-time map; the reference is the trajectory's own, there."""
    ref = by_name(trajectory)
    meta, log = read_log(r["log"]) if r.get("log") else ({}, np.empty((0, len(QCOL))))
    truth = np.asarray(r.get("truth", np.empty((0, 5))))
    failsafes: dict[str, int] = {}
    for code in log[:, QCOL["failsafe"]].astype(int) if len(log) else ():
        if code:
            failsafes[FAILSAFES[code]] = failsafes.get(FAILSAFES[code], 0) + 1
    if len(log) and len(truth):
        t = np.interp(truth[:, 0], log[:, QCOL["realtime"]], log[:, QCOL["t_traj"]])
        # before the log's first cycle the plan had not started: those samples precede the trajectory
        t = np.where(truth[:, 0] < log[0, QCOL["realtime"]], -math.inf, t)
        keep = np.isfinite(t)
        t, positions = t[keep], truth[keep, 1:5]
        reference = np.array([ref.sample(max(0.0, v))[0:4] for v in t]).reshape(-1, 4)
    else:
        t, positions, reference = np.empty(0), np.empty((0, 4)), np.empty((0, 4))
    code = r.get("returncode")
    flew_track = len(log) > 0 and PHASES.index("track") in set(log[:, QCOL["phase"]].astype(int))
    if code == EXIT_FLOWN:
        status = ("pose_lost" if "pose_lost" in failsafes else "stopped" if "signal" in failsafes
                  else "flown" if flew_track else "takeoff_failed")
    else:
        status = _STATUS_OF_EXIT.get(code, "failed_after_arming")
    commands = (np.column_stack([log[:, QCOL["t_traj"]], log[:, [QCOL[f"c{k}"] for k in range(4)]]]) if len(log)
                else np.empty((0, 5)))
    return Flight(how, scheme, meta.get("gain_set", ""), trajectory, status, t, positions, reference, commands,
                  failsafes, {"lateness_us_p99": float(np.percentile(log[:, QCOL["lateness_us"]], 99))
                              if len(log) else math.nan},
                  {k: str(r[k]) for k in ("log",) if r.get(k)})
