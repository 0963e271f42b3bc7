"""The floor under the live vehicle: it starts there, lands there, and cannot fall through.

The live `sitl` and the batch flights (tools.flights.batch_flight) start on the
ground, disarmed, as a real vehicle does. The contact is a
constraint applied after each physics step, not a spring (a stiff spring at
a 2 ms step would ring): touching down stops the vehicle (an inelastic
landing on skids), and while it rests the legs hold it level with its yaw
kept. It lifts off as soon as its thrust outweighs it, because the next step
then carries it above the floor.
"""
from __future__ import annotations

import math

from bridge.kernel import kernel


@kernel
def ground_contact(x, ground_z):
    """Apply the floor at height ground_z [m, W z up] to the state x in place; True when resting on it."""
    if x[2] > ground_z or (x[2] == ground_z and x[5] > 0.0):
        return False
    x[2] = ground_z
    for i in range(3, 6):  # velocity: stopped by the floor and by friction
        x[i] = 0.0
    # Level the attitude, keeping the heading: q = (cos(psi/2), 0, 0, sin(psi/2)).
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    psi = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    x[6] = math.cos(0.5 * psi)
    x[7] = 0.0
    x[8] = 0.0
    x[9] = math.sin(0.5 * psi)
    for i in range(10, 13):
        x[i] = 0.0
    return True
