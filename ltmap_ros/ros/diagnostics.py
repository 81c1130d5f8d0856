"""Error counting: a node counts bad inputs and logs them rate-limited, never dies on one."""

from __future__ import annotations

import math
import time
from typing import Any


class ErrorCounter:
    """Counts bad inputs and logs them at most once per period, so a node never dies on one.

    :param logger: the node's logger.
    :param what: what failed, e.g. ``'image conversion'``.
    :param period_s: minimum time between two log lines [s].
    """

    def __init__(self, logger: Any, what: str, period_s: float = 5.0) -> None:
        self._logger = logger
        self._what = what
        self._period_s = period_s
        self._last_log = -math.inf
        self.count = 0

    def record(self, error: BaseException) -> None:
        """Count ``error`` and log it if the last log line is older than the period.

        :param error: the exception that was caught.
        """
        self.count += 1
        now = time.monotonic()
        if now - self._last_log >= self._period_s:
            self._last_log = now
            self._logger.warning(f'{self._what} failed ({self.count} so far): {error}')
