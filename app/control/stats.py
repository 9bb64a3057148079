"""Pick statistics of a dashboard session: the paper's counters and the history of picks.

pr = N_g / N_t (successful picks over attempts), or = N_g / N_o (successful picks over the objects of the
session's first frame), picks per hour over the time since the first attempt; `history` steps the chart
at each outcome; `picks` keeps the latest outcomes (newest first) for the History panel and
`GET /api/picks`.

Thread: written by the controller thread only; `to_json` and `recent` may be read from any thread (they
copy under a lock).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

from robot.executor import Outcome

KEEP_PICKS = 200
"""How many outcomes the History keeps."""


class PickStats:
    """Counters, the chart's history and the latest outcomes (see the module docstring)."""

    def __init__(self) -> None:
        self.attempts = 0
        self.successes = 0
        self.objects = 0
        """N_o: objects in the first frame of this session."""
        self.first_attempt_t: float | None = None
        self.history: list[tuple[float, int, int]] = []
        """(time, attempts, successes) after every outcome, for the chart."""
        self._picks: deque[dict[str, Any]] = deque(maxlen=KEEP_PICKS)
        self._lock = threading.Lock()

    def attempted(self) -> None:
        """An approval was accepted (controller thread)."""
        with self._lock:
            self.attempts += 1
            if self.first_attempt_t is None:
                self.first_attempt_t = time.time()

    def finished(self, outcome: Outcome, recording_frame: int | None) -> dict[str, Any]:
        """An approved pick ended (controller thread); returns its History row."""
        row = {
            "plan_id": outcome.plan_id,
            "time": round(time.time(), 3),
            "object": outcome.object_id,
            "label": outcome.label,
            "score": round(outcome.score, 4),
            "outcome": "success" if outcome.success else outcome.kind,
            "reason": "" if outcome.success else outcome.reason,
            "duration_s": round(outcome.duration_s, 2),
            "frame": recording_frame,
        }
        with self._lock:
            if outcome.success:
                self.successes += 1
            self.history.append((time.time(), self.attempts, self.successes))
            self._picks.appendleft(row)
        return row

    def recent(self) -> list[dict[str, Any]]:
        """The latest outcomes, newest first (any thread)."""
        with self._lock:
            return list(self._picks)

    def to_json(self) -> dict[str, Any]:
        with self._lock:
            pr = self.successes / self.attempts if self.attempts else 0.0
            orr = self.successes / self.objects if self.objects else 0.0
            hours = (time.time() - self.first_attempt_t) / 3600.0 if self.first_attempt_t else 0.0
            # Less than a minute of picking says nothing about an hourly rate.
            pph = self.successes / hours if hours >= 1 / 60 else 0.0
            return {
                "attempts": self.attempts,
                "successes": self.successes,
                "pr": round(pr, 4),
                "or": round(orr, 4),
                "picks_per_hour": round(pph, 1),
            }
