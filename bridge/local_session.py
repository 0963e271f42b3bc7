"""An in-process stand-in for the zenoh Session calls `sitl` and `outer-loop` make (the lockstep pipeline).

Each program gets its own LocalSession on one shared LocalRouter, as each
process opens its own session on a router. The same calls
(declare_publisher / declare_subscriber / put / try_recv / close) on exact
keys, no wildcards; a put is delivered at once, in the putting thread, to
every subscriber of its key in any session: a callback is called, a ring
keeps the newest `size` samples as zenoh's RingChannel does. Closing a
session undeclares its own subscribers only. The bytes
are the programs' own (the pose codec, the plan epoch, the status JSON); only
the network between them is gone, so a lockstep run decides nothing on how
a router happens to schedule its threads.
"""
from __future__ import annotations

from collections import defaultdict, deque


class _Payload:
    __slots__ = ("_data",)

    def __init__(self, data: bytes):
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class LocalSample:
    __slots__ = ("key_expr", "payload")

    def __init__(self, key: str, data: bytes):
        self.key_expr = key
        self.payload = _Payload(data)


class LocalRing:
    """A subscriber's ring (zenoh.handlers.RingChannel's behaviour: full, the oldest sample goes)."""

    def __init__(self, size: int):
        self._samples: deque = deque(maxlen=size)

    def __call__(self, sample: LocalSample) -> None:
        self._samples.append(sample)

    def try_recv(self) -> LocalSample | None:
        return self._samples.popleft() if self._samples else None


class _Subscriber:
    def __init__(self, router: "LocalRouter", key: str, handler):
        self._router, self._key, self._handler = router, key, handler
        self.try_recv = getattr(handler, "try_recv", None)

    def undeclare(self) -> None:
        subscribers = self._router.subscribers[self._key]
        if self._handler in subscribers:
            subscribers.remove(self._handler)


class _Publisher:
    def __init__(self, router: "LocalRouter", key: str):
        self._router, self.key = router, key

    def put(self, payload) -> None:
        self._router.put(self.key, payload)

    def undeclare(self) -> None:
        pass


class LocalRouter:
    def __init__(self):
        self.subscribers: dict[str, list] = defaultdict(list)
        self.puts: dict[str, int] = defaultdict(int)   # per key: what the programs published

    def put(self, key: str, payload) -> None:
        data = bytes(payload)
        self.puts[key] += 1
        for handler in list(self.subscribers[key]):
            handler(LocalSample(key, data))


class LocalSession:
    def __init__(self, router: LocalRouter):
        self.router = router
        self._mine: list[_Subscriber] = []

    def ring_handler(self, size: int) -> LocalRing:
        return LocalRing(size)

    def declare_publisher(self, key: str, **_qos) -> _Publisher:
        return _Publisher(self.router, key)

    def declare_subscriber(self, key: str, handler) -> _Subscriber:
        self.router.subscribers[key].append(handler)
        sub = _Subscriber(self.router, key, handler)
        self._mine.append(sub)
        return sub

    def put(self, key: str, payload) -> None:
        self.router.put(key, payload)

    def close(self) -> None:
        for sub in self._mine:
            sub.undeclare()
        self._mine.clear()
