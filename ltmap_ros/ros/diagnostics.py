"""Error counting and /diagnostics values.

A node counts bad inputs and logs them rate-limited, and never dies on one.
"""

from __future__ import annotations

import math
import time
from typing import Any, Mapping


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


def diagnostic_text(value: Any) -> str:
    """Return a state value as diagnostics text (``true``/``false``, 6 significant digits)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return f'{value:.6g}' if math.isfinite(value) else str(value)
    return str(value)


def flat_values(state: Mapping[str, Any]) -> list[tuple[str, str]]:
    """Return a ``~/state`` dictionary as sorted ``(key, text)`` pairs, nested keys dotted.

    :param state: the state (values: numbers, strings, lists, nested dictionaries).
    :returns: e.g. ``[('stamp_faults.compass_repeated', '2'), ('viewframes', '7')]``.
    """
    out: list[tuple[str, str]] = []
    for key, value in state.items():
        if isinstance(value, Mapping):
            out.extend((f'{key}.{inner}', text) for inner, text in flat_values(value))
        else:
            out.append((str(key), diagnostic_text(value)))
    return sorted(out)
