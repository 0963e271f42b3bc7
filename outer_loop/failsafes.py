"""The outer loop's pose failsafes, shared by the live process (outer_loop/main.py) and the batch loop
(tools/batch_flight.py) so the batch robustness maps fly the same policy as the live flights:

- the newest pose older than STALE_POSE_S: the law keeps running (and adapting, as live) but the
  vehicle gets a level setpoint (zero tilt, zero climb, yaw rate zero) through its own attitude
  controller, whatever the law's kind;
- older than LOST_POSE_S: LAND takes over and the flight is over.

Age is measured from the sample's capture time, so a slow link and a lost link both count.
"""
STALE_POSE_S = 0.2   # six 30 Hz frames, or 190 ms of added latency at 30 Hz
LOST_POSE_S = 1.0
