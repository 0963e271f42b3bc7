"""Is the autopilot flying what this outer loop sends? A watch on its reported target (ATTITUDE_TARGET).

A second MAVLink client streaming its own SET_ATTITUDE_TARGET is obeyed by
an autopilot that does not refuse other systems (ArduCopter without
MAV_OPTIONS bit 0, sitl without it): the vehicle flies whichever setpoint
came last, and nothing in our own telemetry says so. The autopilot reports
the target it is flying, though: ATTITUDE_TARGET's quaternion (ArduCopter:
the attitude controller's target after its input shaping; sitl: the
embedded controller's) and its thrust (sitl and the QBall firmware: the
climb it was sent, as a thrust; ArduCopter: the throttle its climb
controller chose, which no setpoint of ours predicts, so the profile says
whether it is compared).

The watch keeps what was sent over the last `window_s` (the shaping's time
constant, a few times over, plus the link's delay) and calls a report
foreign when its roll or pitch lies more than `tilt_margin_rad` outside the
range sent in that window (its thrust more than `thrust_margin` outside,
where compared). A rogue that interleaves its setpoints with ours is seen
only in some reports, so the alarm is a count: `foreign_needed` foreign
reports within `count_window_s`. Another mode (the safety pilot's switch)
flies targets of its own too, and the mode is known only from the 1 Hz
HEARTBEAT: so the count makes a suspicion, and the alarm is raised only once
a HEARTBEAT received after the suspicion began still shows our mode
(`confirm`). Pure: the caller gives every time.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

TILT_MARGIN_RAD = 0.05      # 2.9 deg: above the shaping's overshoot and the float32 round trip
THRUST_MARGIN = 0.05        # of the normalized thrust (0.5 = hover climb 0)
FOREIGN_NEEDED = 3          # foreign reports ...
COUNT_WINDOW_S = 1.0        # ... within this long raise the alarm
MIN_WINDOW_S = 0.3          # the shortest window of what was sent (a vehicle without input shaping)


def window_for(input_tc_s: float) -> float:
    """How far back a report may still be following a setpoint: three shaping time constants (95 % of a
    first-order step) plus a 0.1 s allowance for the link and the report's own period."""
    return max(MIN_WINDOW_S, 3.0 * input_tc_s + 0.1)


@dataclass(frozen=True)
class Foreign:
    """The report that raised the alarm, and what had been sent around it."""
    t: float
    reported: tuple[float, float, float]        # roll, pitch [rad] (W), thrust
    sent_lo: tuple[float, float, float]
    sent_hi: tuple[float, float, float]
    count: int

    def describe(self) -> str:
        names = ("roll", "pitch", "thrust")
        parts = [f"{n} {r:+.3f} (sent {lo:+.3f}..{hi:+.3f})"
                 for n, r, lo, hi in zip(names, self.reported, self.sent_lo, self.sent_hi, strict=True)]
        return f"{self.count} reports in {COUNT_WINDOW_S:g} s off what was sent: " + ", ".join(parts)


class TargetWatch:
    def __init__(self, window_s: float, compare_thrust: bool, tilt_margin_rad: float = TILT_MARGIN_RAD,
                 thrust_margin: float = THRUST_MARGIN, foreign_needed: int = FOREIGN_NEEDED):
        self.window_s = window_s
        self.compare_thrust = compare_thrust
        self.margins = (tilt_margin_rad, tilt_margin_rad, thrust_margin)
        self.foreign_needed = foreign_needed
        self._sent: deque = deque()           # (t, roll, pitch, thrust)
        self._foreign: deque = deque()        # times of foreign reports
        self._since: float | None = None      # when sending began: a report before a window of it may be older
        self.reports = 0
        self.foreign_reports = 0
        self.suspect: Foreign | None = None   # enough foreign reports, not yet confirmed in our mode
        self.alarm: Foreign | None = None

    def sent(self, t: float, roll: float, pitch: float, thrust: float) -> None:
        if self._since is None:
            self._since = t
        self._sent.append((t, roll, pitch, thrust))
        while self._sent and self._sent[0][0] < t - self.window_s:
            self._sent.popleft()

    def clear(self) -> None:
        """Forget what was sent and suspected (a landing, another mode: its targets are not ours to judge)."""
        self._sent.clear()
        self._since = None
        self.suspect = None
        self._foreign.clear()

    def reported(self, t: float, roll: float, pitch: float, thrust: float) -> Foreign | None:
        """Judge one ATTITUDE_TARGET received at t; the suspicion it leaves (None: none)."""
        while self._foreign and self._foreign[0] < t - COUNT_WINDOW_S:
            self._foreign.popleft()
        if not self._foreign:
            self.suspect = None
        if self._since is None or t - self._since < self.window_s:
            return self.suspect   # nothing of ours yet, or the target may still be the one before ours
        recent = [s for s in self._sent if s[0] >= t - self.window_s]
        if not recent:
            return self.suspect   # we have stopped sending: nothing to compare with
        self.reports += 1
        lo = tuple(min(s[k] for s in recent) for k in (1, 2, 3))
        hi = tuple(max(s[k] for s in recent) for k in (1, 2, 3))
        got = (roll, pitch, thrust)
        axes = 3 if self.compare_thrust else 2
        if any(not (lo[k] - self.margins[k] <= got[k] <= hi[k] + self.margins[k]) for k in range(axes)):
            self.foreign_reports += 1
            self._foreign.append(t)
            if self.suspect is None and len(self._foreign) >= self.foreign_needed:
                self.suspect = Foreign(t, got, lo, hi, len(self._foreign))
        return self.suspect

    def confirm(self, t_heartbeat: float, in_our_mode: bool) -> Foreign | None:
        """The newest HEARTBEAT (received at t_heartbeat) and whether it shows our mode: a suspicion older than
        a heartbeat in our mode becomes the alarm (it stays raised); one in another mode is forgotten."""
        if self.suspect is not None and t_heartbeat > self.suspect.t:
            if in_our_mode:
                self.alarm = self.alarm or self.suspect
            self.suspect = None
            self._foreign.clear()
        return self.alarm

    def counters(self) -> dict:
        return {"reports": self.reports, "foreign": self.foreign_reports}
