"""StampPairing: images and compass readings paired by stamp, whatever order they arrive in."""

from __future__ import annotations

import numpy as np
import pytest

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.pairing import CompassSample, StampPairing


def test_pairing_gives_every_image_the_reading_of_its_stamp_whatever_the_order() -> None:
    def sample(t: int) -> CompassSample:
        return CompassSample(t, yaw=t / 100.0, position=np.array([t, 0.0, 0.0]))

    # the image at 10 arrives before the odometry at 10: it waits for it
    pairing: StampPairing[str] = StampPairing(max_wait=0.5)
    assert pairing.add_compass(sample(0)) == []
    assert pairing.add_image(10, 'a') == []
    assert pairing.waiting == 1
    released = pairing.add_compass(sample(10))
    assert [(item, s.stamp_ns) for item, s in released] == [('a', 10)]
    # odometry at 20 and 30 before the image at 25: the image takes 20 at once
    pairing.add_compass(sample(20))
    pairing.add_compass(sample(30))
    released = pairing.add_image(25, 'b')
    assert [(item, s.stamp_ns) for item, s in released] == [('b', 20)]
    # an out-of-order reading is dropped
    assert pairing.add_compass(sample(5)) == [] and pairing.latest(29).stamp_ns == 20
    # nothing newer comes: a later image beyond max_wait releases it; flush releases the rest
    assert pairing.add_image(40, 'c') == []
    released = pairing.add_image(40 + 600_000_000, 'd')
    assert [(item, s.stamp_ns) for item, s in released] == [('c', 30)]
    assert [(item, s.stamp_ns) for item, s in pairing.flush()] == [('d', 30)]
    # max_wait None: an image waits however much newer the next images are
    patient: StampPairing[str] = StampPairing(max_wait=None)
    patient.add_compass(sample(0))
    assert patient.add_image(10, 'p') == [] and patient.add_image(10 ** 12, 'q') == []
    assert [(item, s.stamp_ns) for item, s in patient.add_compass(sample(10))] == [('p', 10)]
    assert patient.waiting == 1
    # before any reading: paired with None
    early: StampPairing[str] = StampPairing(max_wait=0.0)
    early.add_image(1, 'x')
    assert early.add_image(2, 'y') == [('x', None)]
    with pytest.raises(ConfigError):
        StampPairing(max_wait=-1.0)
    with pytest.raises(ConfigError):
        StampPairing(history=0)


def test_pairing_keeps_only_the_history_it_is_given() -> None:
    pairing: StampPairing[str] = StampPairing(max_wait=None, history=3)
    for t in range(5):
        pairing.add_compass(CompassSample(t * 10, yaw=float(t), position=None))
    assert pairing.readings == 3
    assert pairing.latest(5) is None            # readings 0 and 10 were forgotten
    assert pairing.latest(25).stamp_ns == 20


def test_an_image_superseded_while_the_compass_is_late_is_dropped_not_released() -> None:
    ms = 1_000_000

    def sample(t_ms: int) -> CompassSample:
        return CompassSample(t_ms * ms, yaw=t_ms / 1000.0, position=None)

    pairing: StampPairing[str] = StampPairing(max_wait=0.0, supersede_lag=0.25)
    pairing.add_compass(sample(0))
    assert pairing.add_image(100 * ms, 'a') == []
    # b arrives before a's reading: a is stale (the compass is only 100 ms behind it)
    assert pairing.add_image(200 * ms, 'b') == [] and pairing.superseded == 1
    assert pairing.waiting == 1
    assert [(item, s.stamp_ns) for item, s in pairing.add_compass(sample(200))] == \
        [('b', 200 * ms)]
    # a reading that came in time releases its image as always
    pairing.add_compass(sample(300))
    assert [item for item, _ in pairing.add_image(300 * ms, 'c')] == ['c']
    # the compass stopped (last reading 300 ms): images 700 ms and more behind are released
    # by the next image, with the last reading, as without the rule
    assert pairing.add_image(1000 * ms, 'd') == []
    released = pairing.add_image(1100 * ms, 'e')
    assert [(item, s.stamp_ns) for item, s in released] == [('d', 300 * ms)]
    assert pairing.superseded == 1
    # without the rule the stale image is released (and processed)
    plain: StampPairing[str] = StampPairing(max_wait=0.0)
    plain.add_compass(sample(0))
    plain.add_image(100 * ms, 'a')
    assert [(item, s.stamp_ns) for item, s in plain.add_image(200 * ms, 'b')] == [('a', 0)]
    assert plain.superseded == 0
    with pytest.raises(ConfigError):
        StampPairing(supersede_lag=-0.1)
