"""Which uploads may send chunks now: at most `limit` at once, the others wait their turn in arrival order.

Every unit sending at once costs the service memory in the transport (each link holds the chunk it is
receiving while the intake's writers are busy: about 15 MiB per sending unit with 4 MiB chunks), so
the intake admits a bounded number of uploads and answers the others' status queries with their place
in line (`ChunkStatus.admitted = False`, `position`). A unit that waits sees progress ("waiting to
send: 3rd in line"), never an error. An admitted upload keeps its slot while it is active; one whose
unit has said nothing for `idle_s` (gone, or its link down) gives the slot to the next in line and
queues again when it comes back.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Hashable

DEFAULT_LIMIT = 4
DEFAULT_IDLE_S = 10.0


class Admission:
    """Slots for uploads sending chunks: `ask(key)` returns 0 when admitted, else the 1-based place in line."""

    def __init__(self, limit: int = DEFAULT_LIMIT, *, idle_s: float = DEFAULT_IDLE_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if limit < 1:
            raise ValueError(f"admission limit {limit} must be at least 1 upload")
        self.limit, self.idle_s, self.clock = limit, idle_s, clock
        self._admitted: dict[Hashable, float] = {}  # key -> last heard of, s (clock)
        self._waiting: OrderedDict[Hashable, float] = OrderedDict()  # in arrival order
        self._lock = threading.Lock()

    def ask(self, key: Hashable) -> int:
        """An upload asks to send (its status query): 0 when it may, else its place among those waiting."""
        now = self.clock()
        with self._lock:
            self._expire(now)
            if key in self._admitted:
                self._admitted[key] = now
                return 0
            self._waiting[key] = now  # a key already waiting keeps its place
            self._fill(now)
            if key in self._admitted:
                return 0
            return list(self._waiting).index(key) + 1

    def touch(self, key: Hashable) -> None:
        """Note activity of an admitted upload (a chunk arrived): it keeps its slot."""
        with self._lock:
            if key in self._admitted:
                self._admitted[key] = self.clock()

    def release(self, key: Hashable) -> None:
        """An upload is done sending (all chunks held, committed or judged): free its slot or place."""
        with self._lock:
            self._admitted.pop(key, None)
            self._waiting.pop(key, None)
            self._fill(self.clock())

    @property
    def sending(self) -> int:
        """How many uploads hold a slot now."""
        with self._lock:
            return len(self._admitted)

    def _expire(self, now: float) -> None:
        for key in [k for k, seen in self._admitted.items() if now - seen > self.idle_s]:
            del self._admitted[key]
        for key in [k for k, seen in self._waiting.items() if now - seen > self.idle_s]:
            del self._waiting[key]  # a waiting unit that stopped asking loses its place
        self._fill(now)

    def _fill(self, now: float) -> None:
        while self._waiting and len(self._admitted) < self.limit:
            key, _ = self._waiting.popitem(last=False)
            self._admitted[key] = now
