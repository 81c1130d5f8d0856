"""Landmark tracking through every frame of a teach run: one identity while the bearing drifts.

Between two viewframes 0.5-1 m apart descriptor matching alone pairs few landmarks; between two
frames 0.05-0.2 m apart most landmarks move little and match again. :class:`LandmarkTracker`
carries each landmark's identity from frame to frame (mutual-nearest descriptors within a
bearing gate, as the tree matches) and gives every sighting the descriptor of the track's first
sighting, so that a landmark the tree stored once matches itself exactly later on (the paper:
"each landmark is identified by a unique id, which can most simply be its descriptor"). It
also counts how many frames each track was seen in (a landmark seen once or twice is not worth
storing) and how far its bearing has moved since its first sighting (a landmark that barely
moves is far, or was not seen long enough to tell). Pure numpy (no OpenCV): it works on
viewframes.
"""

from __future__ import annotations

import numpy as np

from ltmap_ros.core.matching import match_landmarks
from ltmap_ros.core.viewframe import Viewframe


class LandmarkTracker:
    """Carries landmark identities from one frame to the next.

    :param max_angle: largest bearing change [rad] of a landmark between consecutive frames
        (the frames must be in one common, compass-aligned frame).
    :param max_hamming: largest descriptor distance [bits] between consecutive sightings.
    :param max_gap: a track missed in up to this many frames in a row goes on when the
        landmark is seen again (0: a track ends at its first miss). ORB re-detects a landmark
        in the next frame about two times in three, so most tracks end at a single miss;
        bridging short gaps keeps one identity for the landmarks that come back. The landmark
        is paired with the last sighting of a missed track, mutual nearest within
        ``max_angle`` and ``max_hamming``, after the pairs with the previous frame.
    """

    def __init__(self, max_angle: float, max_hamming: int, max_gap: int = 0) -> None:
        if int(max_gap) < 0:
            raise ValueError(f'max_gap must be >= 0 frames, got {max_gap!r}')
        self.max_angle = float(max_angle)
        self.max_hamming = int(max_hamming)
        self.max_gap = int(max_gap)
        # last frame: bearings, descriptors as seen, track ids, the tracks' first descriptors
        # and first bearings
        self._previous: tuple[np.ndarray, ...] | None = None
        # tracks missed in the last frame (at most max_gap frames ago): their last sighting's
        # bearings, descriptors, track ids, first descriptors, first bearings, and the frame
        # it was in
        self._missed: tuple[np.ndarray, ...] | None = None
        self._frame = 0
        self._next_id = 0
        self._counts: dict[int, int] = {}
        self._spans: dict[int, float] = {}   # largest bearing change from the first [rad]

    def add(self, view: Viewframe) -> tuple[Viewframe, np.ndarray]:
        """Track the landmarks of the next frame.

        :param view: the frame's landmarks, aligned to the previous frames.
        :returns: the view with each landmark's descriptor replaced by its track's first one
            (same bearings, stamp and position), and the (N,) int64 track ids.
        """
        count = len(view)
        ids = np.full(count, -1, dtype=np.int64)
        canonical = np.array(view.descriptors, copy=True)
        first = np.array(view.bearings, dtype=np.float64, copy=True)
        previous = self._previous
        if previous is not None and count:
            bearings, descriptors, previous_ids, previous_canonical, previous_first = previous
            matches = match_landmarks(view.bearings, view.descriptors, bearings, descriptors,
                                      self.max_hamming, self.max_angle)
            ids[matches.query] = previous_ids[matches.reference]
            canonical[matches.query] = previous_canonical[matches.reference]
            first[matches.query] = previous_first[matches.reference]
        if self.max_gap and self._missed is not None and count:
            self._bridge(view, ids, canonical, first)
        new = ids < 0
        ids[new] = np.arange(self._next_id, self._next_id + int(new.sum()))
        self._next_id += int(new.sum())
        cosines = np.clip(np.sum(first * view.bearings, axis=1), -1.0, 1.0)
        for track, span in zip(ids.tolist(), np.arccos(cosines).tolist()):
            self._counts[track] = self._counts.get(track, 0) + 1
            if span > self._spans.get(track, 0.0):
                self._spans[track] = span
        if self.max_gap:
            self._remember_missed(ids)
        self._previous = (view.bearings, view.descriptors, ids, canonical, first)
        self._frame += 1
        return Viewframe(view.bearings, canonical, view.stamp, view.position), ids

    def _bridge(self, view: Viewframe, ids: np.ndarray, canonical: np.ndarray,
                first: np.ndarray) -> None:
        """Pair the still unpaired landmarks of ``view`` with missed tracks (in place)."""
        assert self._missed is not None
        bearings, descriptors, missed_ids, missed_canonical, missed_first, _ = self._missed
        free = np.flatnonzero(ids < 0)
        if not len(free) or not len(missed_ids):
            return
        matches = match_landmarks(view.bearings[free], view.descriptors[free], bearings,
                                  descriptors, self.max_hamming, self.max_angle)
        rows = free[matches.query]
        ids[rows] = missed_ids[matches.reference]
        canonical[rows] = missed_canonical[matches.reference]
        first[rows] = missed_first[matches.reference]

    def _remember_missed(self, ids: np.ndarray) -> None:
        """Update the missed tracks after a frame whose landmarks carry ``ids``."""
        parts = []
        if self._missed is not None:
            parts.append(self._missed)
        if self._previous is not None:
            parts.append((*self._previous,
                          np.full(len(self._previous[2]), self._frame - 1, dtype=np.int64)))
        if not parts:
            return
        joined = [np.concatenate([part[k] for part in parts]) for k in range(6)]
        track_ids, frames = joined[2], joined[5]
        # missed now: not seen in this frame, last seen at most max_gap frames before it
        keep = ~np.isin(track_ids, ids) & (frames >= self._frame - self.max_gap)
        self._missed = tuple(array[keep] for array in joined)

    def seen(self, ids: np.ndarray) -> np.ndarray:
        """Return in how many frames each track in ``ids`` was seen so far ((N,) int64)."""
        return np.fromiter((self._counts.get(int(i), 0) for i in ids), dtype=np.int64,
                           count=len(ids))

    def spans(self, ids: np.ndarray) -> np.ndarray:
        """Return how far each track in ``ids`` has moved so far ((N,) float64 [rad]).

        The largest angle between a sighting's bearing and the track's first one: a few
        degrees over a long track is a far landmark (little parallax); 0 for an unknown id.
        """
        return np.fromiter((self._spans.get(int(i), 0.0) for i in ids), dtype=np.float64,
                           count=len(ids))

    def forget(self, ids: np.ndarray, keep: set[int]) -> None:
        """Drop the counts of the tracks in ``ids`` that are not alive and not in ``keep``.

        A track is alive while the last frame saw it, or while it may still be bridged
        (missed for at most ``max_gap`` frames); callers keep the ids of frames they still
        need to count.
        """
        alive = set() if self._previous is None else set(self._previous[2].tolist())
        if self._missed is not None:
            alive.update(self._missed[2].tolist())
        for track in ids.tolist():
            if track not in alive and track not in keep:
                self._counts.pop(track, None)
                self._spans.pop(track, None)

    @property
    def frames(self) -> int:
        """Return how many frames were tracked."""
        return self._frame

    @property
    def tracks(self) -> int:
        """Return how many tracks were started."""
        return self._next_id
