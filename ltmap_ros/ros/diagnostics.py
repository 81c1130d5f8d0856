"""Error counting and /diagnostics values.

A node counts bad inputs and logs them rate-limited, and never dies on one.
"""

from __future__ import annotations

from collections import deque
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


class ImageTimes:
    """Where the time of the last processed images went: waiting, then processing.

    For each image handed to the controller: ``wait`` from its stamp to the start of its
    processing (transport, the executor's queue, the compass pairing) and ``processing`` (the
    controller, up to the command published). Over the last ``window`` images.

    :param window: images kept [count], >= 1.
    """

    def __init__(self, window: int = 200) -> None:
        if window < 1:
            raise ValueError(f'window must be >= 1, got {window}')
        self._wait: deque[float] = deque(maxlen=window)
        self._processing: deque[float] = deque(maxlen=window)
        self.processed = 0

    def add(self, wait_s: float, processing_s: float) -> None:
        """Record one processed image: its wait and its processing time [s]."""
        self.processed += 1
        self._wait.append(float(wait_s))
        self._processing.append(float(processing_s))

    def summary(self) -> dict[str, float]:
        """Return the p50 and p99 [ms] of the wait and the processing over the window.

        :returns: ``wait_p50_ms``, ``wait_p99_ms``, ``processing_p50_ms``,
            ``processing_p99_ms`` (NaN before the first image).
        """
        out = {}
        for name, values in (('wait', self._wait), ('processing', self._processing)):
            ordered = sorted(values)
            for q in (50, 99):
                out[f'{name}_p{q}_ms'] = 1e3 * _quantile(ordered, q / 100.0)
        return out


def _quantile(ordered: list[float], q: float) -> float:
    """Return the ``q`` quantile of sorted values, linearly interpolated (NaN if empty)."""
    if not ordered:
        return math.nan
    position = q * (len(ordered) - 1)
    low = int(math.floor(position))
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (ordered[high] - ordered[low]) * (position - low)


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
