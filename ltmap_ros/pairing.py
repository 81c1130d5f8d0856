"""Pairing camera images with the compass reading of their stamp (no ROS).

The teach and repeat nodes receive images and compass messages (odometry or IMU) on different
topics; :class:`StampPairing` releases each image with the reading ``ltmap teach`` would pair
it with when it reads the same messages from a bag in log-time order.
"""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass
import math
from typing import Callable, Generic, TypeVar

import numpy as np

from ltmap_ros.core.errors import ConfigError

T = TypeVar('T')


@dataclass(frozen=True)
class CompassSample:
    """One compass reading.

    :param stamp_ns: its time [ns].
    :param yaw: yaw [rad] (None for a message that carries only a position).
    :param position: (3,) position [m], or None.
    """

    stamp_ns: int
    yaw: float | None
    position: np.ndarray | None


class StampPairing(Generic[T]):
    """Pairs images with the compass reading of their time, whatever order they arrive in.

    Image and compass messages come on different topics, so the node may receive an image
    before the odometry message of the same instant (and an executor that takes one message
    per subscription at a time lets a 50 Hz odometry queue fall far behind a 10 Hz camera).
    An image is released once a compass reading at or after its stamp has arrived (or, with a
    ``max_wait``, once an image more than ``max_wait`` newer arrives; or on :meth:`flush`),
    paired with the latest reading at or before its stamp: the reading ``ltmap teach`` pairs
    it with when it reads the same messages from a bag in log-time order.

    :param max_wait: how long (in image time) an image waits for its compass reading [s];
        None: until the reading comes (nothing is dropped, as when a bag is replayed).
    :param history: compass readings kept [count], >= 1.
    :raises ConfigError: for a negative wait or an empty history.
    """

    def __init__(self, max_wait: float | None = 0.5, history: int = 1000) -> None:
        if max_wait is not None and not (math.isfinite(max_wait) and max_wait >= 0.0):
            raise ConfigError(f'pairing max_wait is {max_wait} s; allowed: >= 0, or None')
        if history < 1:
            raise ConfigError(f'pairing history is {history}; allowed: >= 1')
        self._max_wait_ns = None if max_wait is None else int(round(max_wait * 1e9))
        self._stamps: deque[int] = deque(maxlen=history)
        self._samples: deque[CompassSample] = deque(maxlen=history)
        self._pending: deque[tuple[int, T]] = deque()

    def add_compass(self, sample: CompassSample) -> list[tuple[T, CompassSample | None]]:
        """Add a compass reading; return the images it releases, oldest first.

        A reading older than the newest one kept is dropped (out of order).

        :param sample: the reading.
        :returns: ``[(image, paired reading or None)]``.
        """
        if self._stamps and sample.stamp_ns < self._stamps[-1]:
            return []
        self._stamps.append(sample.stamp_ns)
        self._samples.append(sample)
        return self._release(lambda stamp: stamp <= sample.stamp_ns)

    def add_image(self, stamp_ns: int, item: T) -> list[tuple[T, CompassSample | None]]:
        """Add an image taken at ``stamp_ns``; return the images ready now, oldest first.

        :param stamp_ns: the image time [ns].
        :param item: what to hand back with its reading (the image, its stamp...).
        :returns: ``[(image, paired reading or None)]``.
        """
        self._pending.append((int(stamp_ns), item))
        newest = self._stamps[-1] if self._stamps else None
        wait = self._max_wait_ns
        return self._release(lambda stamp: (newest is not None and stamp <= newest)
                             or (wait is not None and stamp_ns - stamp > wait))

    def flush(self) -> list[tuple[T, CompassSample | None]]:
        """Release every waiting image with the best reading there is (shutdown, save)."""
        return self._release(lambda stamp: True)

    def latest(self, stamp_ns: int) -> CompassSample | None:
        """Return the latest reading at or before ``stamp_ns`` [ns], or None."""
        index = bisect.bisect_right(self._stamps, stamp_ns)
        return self._samples[index - 1] if index else None

    @property
    def waiting(self) -> int:
        """Return how many images wait for their compass reading."""
        return len(self._pending)

    @property
    def readings(self) -> int:
        """Return how many compass readings are kept."""
        return len(self._samples)

    def _release(self, ready: Callable[[int], bool]) -> list[tuple[T, CompassSample | None]]:
        out = []
        while self._pending and ready(self._pending[0][0]):
            stamp, item = self._pending.popleft()
            out.append((item, self.latest(stamp)))
        return out


__all__ = ['CompassSample', 'StampPairing']
