"""Which messages of a fast stream go over a slow link (a telemetry radio), free of ROS.

`Decimator` keeps, per stream key (a topic, or a topic and a prediction method), the stamp and
warning level of the last message it let through. A message passes when

- it is the first of its key, or
- its stamp is at least `period_s` after the last one passed (stamp time, so a replay at any
  speed is decimated as the live flight was), or
- its stamp is earlier than the last one passed (a replay that starts again, a restarted
  estimator: a new stream), or
- its warning level differs from the last one passed: a change of warning never waits for the
  next period.

`period_s` = 0 lets everything through.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Hashable

# A stamp this close to the next period counts as on it: 10 Hz stamps that sum to 0.9999999 s
# must not be held back to 1.1 s.
_TOLERANCE = 1e-6


@dataclass
class Decimator:
    """At most one message per `period_s` of stamp time per key, and every change of level."""

    period_s: float
    _last: dict[Hashable, tuple[float, int]] = field(default_factory=dict, init=False,
                                                     repr=False)

    def __post_init__(self) -> None:
        if not math.isfinite(self.period_s) or self.period_s < 0.0:
            msg = f'period_s must be finite and >= 0, got {self.period_s}'
            raise ValueError(msg)

    def offer(self, key: Hashable, stamp_s: float, level: int = 0) -> bool:
        """True if the message of `key` stamped `stamp_s` with warning `level` goes out."""
        if not math.isfinite(stamp_s):
            return True     # cannot be placed in time: passed, and the stream goes on as it was
        last = self._last.get(key)
        if (last is None or self.period_s == 0.0 or level != last[1] or stamp_s < last[0]
                or stamp_s - last[0] >= self.period_s * (1.0 - _TOLERANCE)):
            self._last[key] = (stamp_s, level)
            return True
        return False
