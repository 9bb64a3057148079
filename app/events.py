"""The dashboard's event bus: every state transition as a numbered JSON-able dict (for `/api/events`).

Thread safety: `publish` is called by the controller thread; `since` and `wait` by uvicorn's worker
threads (the SSE handler runs `wait` through `asyncio.to_thread`). A condition variable guards the list.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any


class EventBus:
    """A bounded, numbered history of events with blocking waits."""

    def __init__(self, keep: int = 2000) -> None:
        self._events: deque[dict[str, Any]] = deque(maxlen=keep)
        self._seq = 0
        self._cond = threading.Condition()

    def publish(self, kind: str, /, **data: Any) -> dict[str, Any]:
        with self._cond:
            self._seq += 1
            ev = {"seq": self._seq, "t": round(time.time(), 4), "kind": kind, **data}
            self._events.append(ev)
            self._cond.notify_all()
            return ev

    @property
    def last_seq(self) -> int:
        with self._cond:
            return self._seq

    def since(self, seq: int) -> list[dict[str, Any]]:
        """Events numbered above `seq`, oldest first."""
        with self._cond:
            return [e for e in self._events if e["seq"] > seq]

    def wait(self, seq: int, timeout: float) -> list[dict[str, Any]]:
        """Events above `seq`, waiting up to `timeout` seconds for the first one."""
        with self._cond:
            self._cond.wait_for(lambda: self._seq > seq, timeout=timeout)
            return [e for e in self._events if e["seq"] > seq]
