"""A delay line: samples held until their due time, released in due order (ties in the order they came).

The one implementation of "this sample arrives later, or not at all" that the
motion-capture emulator (sitl.mocap_emulator), the batch loop's pose and
command links (tools.flights.batch_flight) and the live impairment relay
(bridge.lab.impaired_relay) share. A jitter larger than the sample spacing
reorders samples, as on a real network; equal due times keep their order.

The kernels work on three arrays of one capacity (due time, push order, slot
used) and a one-slot push counter, so compiled code holds its payloads in
arrays of its own indexed by slot; DelayLine is the Python face, holding any
payload and growing as it fills.
"""
from __future__ import annotations

import math

import numpy as np

from bridge.kernel import kernel

# A sample due within this of now is due now: due times are sums of floats (capture time + latency), and a
# sample must not wait a whole step for a rounding error.
RELEASE_TOLERANCE_S = 1e-9


def new_delay_line(capacity: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(due, order, used, counter) for the kernels."""
    return (np.zeros(capacity), np.zeros(capacity, dtype=np.int64), np.zeros(capacity, dtype=np.bool_),
            np.zeros(1, dtype=np.int64))


@kernel
def delay_push(due, order, used, counter, t_due):
    """Hold a sample until t_due; its slot, or -1 when the line is full."""
    for k in range(used.shape[0]):
        if not used[k]:
            used[k] = True
            due[k] = t_due
            order[k] = counter[0]
            counter[0] += 1
            return k
    return -1


@kernel
def delay_pop(due, order, used, t):
    """The slot of the sample to release at t (the earliest due, the first pushed among equals), freed; -1 if
    none is due."""
    best = -1
    for k in range(used.shape[0]):
        if used[k] and due[k] <= t + RELEASE_TOLERANCE_S:
            if best < 0 or due[k] < due[best] or (due[k] == due[best] and order[k] < order[best]):
                best = k
    if best >= 0:
        used[best] = False
    return best


@kernel
def delay_next_due(due, used):
    """The earliest due time held (inf when empty)."""
    t = math.inf
    for k in range(used.shape[0]):
        if used[k] and due[k] < t:
            t = due[k]
    return t


class DelayLine:
    """Any payloads, held and released by the kernels; the capacity doubles when full."""

    def __init__(self, capacity: int = 64):
        self._arrays = new_delay_line(capacity)
        self._payloads: list = [None] * capacity
        self._held = 0

    def __len__(self) -> int:
        return self._held

    def push(self, t_due: float, payload) -> None:
        slot = delay_push(*self._arrays, float(t_due))
        if slot < 0:
            self._grow()
            slot = delay_push(*self._arrays, float(t_due))
        self._payloads[slot] = payload
        self._held += 1

    def pop(self, t: float):
        """The next payload due by t, or None."""
        due, order, used, _ = self._arrays
        slot = delay_pop(due, order, used, float(t))
        if slot < 0:
            return None
        payload, self._payloads[slot] = self._payloads[slot], None
        self._held -= 1
        return payload

    def due(self, t: float) -> list:
        """Every payload due by t, in release order."""
        out = []
        while self._held:
            due, order, used, _ = self._arrays
            slot = delay_pop(due, order, used, float(t))
            if slot < 0:
                break
            out.append(self._payloads[slot])
            self._payloads[slot] = None
            self._held -= 1
        return out

    def next_due(self) -> float:
        """The earliest due time held (inf when empty)."""
        due, _, used, _ = self._arrays
        return delay_next_due(due, used)

    def _grow(self) -> None:
        due, order, used, counter = self._arrays
        n = len(due)
        new = new_delay_line(2 * n)
        new[0][:n], new[1][:n], new[2][:n], new[3][:] = due, order, used, counter
        self._arrays = new
        self._payloads.extend([None] * n)
