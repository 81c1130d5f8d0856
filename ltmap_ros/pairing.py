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


# The stamp faults :class:`StampPairing` counts (``StampPairing.events``), in words.
STAMP_EVENTS = {
    'compass_repeated': 'a compass reading repeats the stamp of the previous one (dropped)',
    'compass_out_of_order': 'a compass reading is older than the previous one (dropped)',
    'compass_jump_forward': 'a compass stamp jumps forwards (held until the next confirms it)',
    'compass_jump_backward': 'a compass stamp jumps backwards (held until the next confirms '
                             'it)',
    'compass_resets': 'the compass clock went back for good: the pairing was reset',
    'image_repeated': 'an image repeats the stamp of the previous one (dropped)',
    'image_backward': 'an image is older than the previous one (the waiting ones released)',
    'image_jump_forward': 'an image stamp jumps forwards',
    'clock_mismatch': 'an image stamp is far from every compass stamp (another clock?): '
                      'paired with no reading',
}


class StampPairing(Generic[T]):
    """Pairs images with the compass reading of their time, whatever order they arrive in.

    Image and compass messages come on different topics, so the node may receive an image
    before the odometry message of the same instant (and an executor that takes one message
    per subscription at a time lets a 50 Hz odometry queue fall far behind a 10 Hz camera).
    An image is released once a compass reading at or after its stamp has arrived (or, with a
    ``max_wait``, once an image more than ``max_wait`` newer arrives; or on :meth:`flush`),
    paired with the latest reading at or before its stamp: the reading ``ltmap teach`` pairs
    it with when it reads the same messages from a bag in log-time order.

    Stamps that go wrong are counted in :attr:`events` (keys: :data:`STAMP_EVENTS`) and
    reported to ``on_event``. Always: a compass reading that repeats the newest stamp is
    dropped, as is one older than it when there is no ``max_jump``. With a ``max_jump``
    (messages of one topic arrive in order, so each stream is checked against itself): a
    compass reading that is not newer than the newest one by at most ``max_jump`` is held as a
    candidate and taken only if the next reading follows it (within ``max_jump``); the next
    reading following the old stream instead drops it (a single bad stamp costs nothing). A
    confirmed candidate in the past resets the pairing (the images waiting are released with
    the old readings, then the old readings are forgotten). An image older than the previous
    image releases the images waiting (they would otherwise wait behind it for ever); a
    forced release pairs an image only with a reading at most ``max_jump`` older. With a
    ``clock_offset``, an image whose stamp is farther than that from the newest reading is
    released at once with no reading (a camera and a compass stamped by different clocks).

    :param max_wait: how long (in image time) an image waits for its compass reading [s];
        None: until the reading comes (nothing is dropped, as when a bag is replayed).
    :param history: compass readings kept [count], >= 1.
    :param max_jump: largest step between two stamps of one stream that is not a jump [s];
        None: no jump detection.
    :param clock_offset: largest distance of an image stamp from the newest compass stamp
        that is not another clock [s]; None: no check.
    :param on_event: ``on_event(kind, text)`` for every counted event (e.g. a warning).
    :param supersede_lag: for a controller, which answers the newest image: an image that a
        newer image releases (``max_wait``) before its own reading came is dropped instead of
        released, counted in :attr:`superseded`, while the compass is merely late (its newest
        reading at most ``supersede_lag`` older than the image) [s]. A compass that has stopped
        (readings further behind) does not hold the images up: they are released as without
        it. None: every image is released.
    :raises ConfigError: for a negative wait, jump, offset or lag, or an empty history.
    """

    def __init__(self, max_wait: float | None = 0.5, history: int = 1000,
                 max_jump: float | None = None, clock_offset: float | None = None,
                 on_event: Callable[[str, str], None] | None = None,
                 supersede_lag: float | None = None) -> None:
        for name, value in (('max_wait', max_wait), ('max_jump', max_jump),
                            ('clock_offset', clock_offset), ('supersede_lag', supersede_lag)):
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f'pairing {name} is {value} s; allowed: >= 0, or None')
        if history < 1:
            raise ConfigError(f'pairing history is {history}; allowed: >= 1')
        self._max_wait_ns = _ns(max_wait)
        self._jump_ns = _ns(max_jump)
        self._offset_ns = _ns(clock_offset)
        self._supersede_ns = _ns(supersede_lag)
        self._on_event = on_event
        self.superseded = 0
        self._stamps: deque[int] = deque(maxlen=history)
        self._samples: deque[CompassSample] = deque(maxlen=history)
        self._pending: deque[tuple[int, T]] = deque()
        self._candidate: CompassSample | None = None
        self._last_image: int | None = None
        self.events: dict[str, int] = dict.fromkeys(STAMP_EVENTS, 0)

    def add_compass(self, sample: CompassSample) -> list[tuple[T, CompassSample | None]]:
        """Add a compass reading; return the images it releases, oldest first.

        :param sample: the reading.
        :returns: ``[(image, paired reading or None)]``.
        """
        stamp = sample.stamp_ns
        if not self._stamps:
            return self._accept(sample)
        newest = self._stamps[-1]
        if stamp == newest:
            self._event('compass_repeated', f'compass stamp {stamp} ns repeated')
            return []
        jump = self._jump_ns
        if jump is None:
            if stamp < newest:
                self._event('compass_out_of_order',
                            f'compass stamp {stamp} ns is before the newest, {newest} ns')
                return []
            return self._accept(sample)
        if newest < stamp <= newest + jump:
            self._candidate = None
            return self._accept(sample)
        candidate = self._candidate
        if candidate is not None and candidate.stamp_ns < stamp <= candidate.stamp_ns + jump:
            self._candidate = None
            out: list[tuple[T, CompassSample | None]] = []
            if candidate.stamp_ns < newest:       # the clock went back for good
                out = self._release_forced()
                self._stamps.clear()
                self._samples.clear()
                self._event('compass_resets',
                            f'compass clock went back from {newest} to {candidate.stamp_ns} '
                            'ns: pairing reset')
            return out + self._accept(candidate) + self._accept(sample)
        self._candidate = sample
        step_s = (stamp - newest) * 1e-9
        if stamp > newest:
            kind = 'compass_jump_forward'
        elif stamp >= newest - jump:
            kind = 'compass_out_of_order'
        else:
            kind = 'compass_jump_backward'
        self._event(kind, f'compass stamp {stamp} ns is {step_s:+.6g} s from the newest')
        return []

    def add_image(self, stamp_ns: int, item: T) -> list[tuple[T, CompassSample | None]]:
        """Add an image taken at ``stamp_ns``; return the images ready now, oldest first.

        :param stamp_ns: the image time [ns].
        :param item: what to hand back with its reading (the image, its stamp...).
        :returns: ``[(image, paired reading or None)]``.
        """
        stamp_ns = int(stamp_ns)
        out: list[tuple[T, CompassSample | None]] = []
        last, jump = self._last_image, self._jump_ns
        if last is not None and jump is not None:
            if stamp_ns == last:
                self._event('image_repeated', f'image stamp {stamp_ns} ns repeated')
                return []
            if stamp_ns < last:
                self._event('image_backward', f'image stamp {stamp_ns} ns is '
                            f'{(last - stamp_ns) * 1e-9:.6g} s before the previous image')
                out = self._release_forced()
            elif stamp_ns > last + jump:
                self._event('image_jump_forward', f'image stamp jumps forwards by '
                            f'{(stamp_ns - last) * 1e-9:.6g} s')
        self._last_image = stamp_ns
        if self._offset_ns is not None and self._stamps and \
                abs(stamp_ns - self._stamps[-1]) > self._offset_ns:
            self._event('clock_mismatch', f'image stamp {stamp_ns} ns is '
                        f'{(stamp_ns - self._stamps[-1]) * 1e-9:+.6g} s from the newest '
                        'compass stamp')
            return out + [(item, None)]
        self._pending.append((stamp_ns, item))
        newest = self._stamps[-1] if self._stamps else None
        wait, lag = self._max_wait_ns, self._supersede_ns

        def superseded(stamp: int) -> bool:      # released by this image, the compass late
            return lag is not None and newest is not None and newest < stamp <= newest + lag

        return out + self._release(lambda stamp: (newest is not None and stamp <= newest)
                                   or (wait is not None and stamp_ns - stamp > wait),
                                   superseded)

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

    @property
    def faults(self) -> int:
        """Return the number of stamp events counted so far (every kind)."""
        return sum(self.events.values())

    def _accept(self, sample: CompassSample) -> list[tuple[T, CompassSample | None]]:
        self._stamps.append(sample.stamp_ns)
        self._samples.append(sample)
        return self._release(lambda stamp: stamp <= sample.stamp_ns)

    def _release_forced(self) -> list[tuple[T, CompassSample | None]]:
        """Release every waiting image, each with a reading at most ``max_jump`` older."""
        out = []
        while self._pending:
            stamp, item = self._pending.popleft()
            sample = self.latest(stamp)
            if sample is not None and self._jump_ns is not None and \
                    stamp - sample.stamp_ns > self._jump_ns:
                sample = None
            out.append((item, sample))
        return out

    def _release(self, ready: Callable[[int], bool],
                 superseded: Callable[[int], bool] | None = None
                 ) -> list[tuple[T, CompassSample | None]]:
        """Release the waiting images from the oldest while ``ready(stamp)``.

        :param superseded: ``superseded(stamp)``: drop that image instead (counted).
        """
        out = []
        while self._pending and ready(self._pending[0][0]):
            stamp, item = self._pending.popleft()
            if superseded is not None and superseded(stamp):
                self.superseded += 1
                continue
            out.append((item, self.latest(stamp)))
        return out

    def _event(self, kind: str, text: str) -> None:
        self.events[kind] += 1
        if self._on_event is not None:
            self._on_event(kind, text)


def _ns(seconds: float | None) -> int | None:
    return None if seconds is None else int(round(seconds * 1e9))


__all__ = ['CompassSample', 'STAMP_EVENTS', 'StampPairing']
