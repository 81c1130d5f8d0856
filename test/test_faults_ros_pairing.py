"""Issue 12, class 1: stamps that jump, repeat or come from another clock (the pairing).

Fails on the code before issue 12: StampPairing took no ``max_jump`` / ``clock_offset`` and
counted nothing; one reading stamped in the future froze the compass for good.
"""

from __future__ import annotations

import numpy as np

from ltmap_ros.pairing import CompassSample, STAMP_EVENTS, StampPairing

MS = 1_000_000
S = 1_000_000_000


def reading(stamp_ns: int) -> CompassSample:
    return CompassSample(stamp_ns, yaw=stamp_ns / S, position=np.zeros(3))


def pairing(max_wait: float | None = 0.0) -> StampPairing[int]:
    return StampPairing(max_wait=max_wait, max_jump=2.0, clock_offset=300.0)


def feed(pair: StampPairing[int], start_ns: int, seconds: float,
         skip: set[int] = frozenset()) -> list[tuple[int, CompassSample | None]]:
    """50 Hz readings and 10 Hz images from ``start_ns``; image item = its stamp."""
    out = []
    for i in range(int(seconds * 50)):
        stamp = start_ns + i * 20 * MS
        if i not in skip:
            out += pair.add_compass(reading(stamp))
        if i % 5 == 4:
            out += pair.add_image(stamp + 10 * MS, stamp + 10 * MS)
    return out + pair.add_compass(reading(start_ns + int(seconds * 50) * 20 * MS - 10 * MS))


def assert_own_time(released: list[tuple[int, CompassSample | None]]) -> None:
    for stamp, sample in released:
        assert sample is not None and 0 <= stamp - sample.stamp_ns <= 20 * MS, (stamp, sample)


def test_one_reading_in_the_future_costs_nothing() -> None:
    for max_wait in (0.0, None):
        pair = pairing(max_wait)
        released = feed(pair, 10 * S, 2.0)
        released += pair.add_compass(reading(10 ** 6 * S))      # 11 days ahead
        released += feed(pair, 12 * S, 4.0)
        assert len(released) == 60 and pair.waiting == 0
        assert_own_time(released)
        assert pair.events['compass_jump_forward'] == 1 and pair.faults == 1


def test_every_stamp_fault_is_counted_and_paired_right_afterwards() -> None:
    pair = pairing()
    out = feed(pair, 10 * S, 1.0)
    out += pair.add_compass(reading(10 * S + 990 * MS))        # repeat of the newest
    out += pair.add_compass(reading(10 * S + 500 * MS))        # out of order
    out += pair.add_compass(reading(3 * S))                    # one far in the past
    out += feed(pair, 11 * S, 1.0)
    assert_own_time(out)
    assert pair.events['compass_repeated'] == 1
    assert pair.events['compass_out_of_order'] == 1
    assert pair.events['compass_jump_backward'] == 1
    assert pair.events['compass_resets'] == 0
    # the clock goes back for good (a bag replayed again, a simulator restart): reset, recover
    out = feed(pair, 1 * S, 2.0)
    assert pair.events['compass_resets'] == 1 and pair.events['compass_jump_backward'] == 2
    assert len(out) == 20 and pair.waiting == 0
    # the image at 1.09 s comes before the reset is confirmed: paired with no reading (the old
    # clock's readings are 10 s apart) or its own; every later one with its own
    assert_own_time([(s, r) for s, r in out if r is not None])
    assert sum(r is None for _, r in out) <= 1
    # images: a repeated stamp is dropped; one from the past releases the waiting ones
    assert [item for item, _ in pair.add_image(3 * S + 500 * MS, 0)] == []
    assert pair.add_image(3 * S + 500 * MS, 1) == []
    assert pair.events['image_repeated'] == 1
    assert [item for item, _ in pair.add_image(3 * S + 200 * MS, 2)] == [0]
    assert pair.events['image_backward'] == 2      # the first after the reset, and this one
    # a forward clock gap is confirmed and taken, without a reset
    out = feed(pair, 60 * S, 1.0)
    assert pair.events['compass_jump_forward'] == 1 and pair.events['compass_resets'] == 1
    assert pair.events['image_jump_forward'] == 1
    assert_own_time(out[1:])


def test_an_image_from_the_future_does_not_hold_the_later_ones() -> None:
    # max_wait None (reliable teach): before, one image stamped an hour ahead held every
    # later image for good
    pair = pairing(max_wait=None)
    out = feed(pair, 10 * S, 1.0)
    out += pair.add_image(10 * S + 3600 * S, -1)
    out += feed(pair, 11 * S, 1.0)
    assert pair.waiting == 0
    assert (-1, None) in out
    assert_own_time([item for item in out if item[0] != -1])
    assert pair.events['clock_mismatch'] == 1 and pair.events['image_backward'] == 1


def test_a_camera_on_another_clock_is_counted_and_never_waits() -> None:
    pair = pairing(max_wait=None)
    for i in range(50):
        pair.add_compass(reading(100 * S + i * 20 * MS))
    out = [item for i in range(10)
           for item in pair.add_image(1_700_000_000 * S + i * 100 * MS, i)]
    assert out == [(i, None) for i in range(10)]
    assert pair.events['clock_mismatch'] == 10 and pair.waiting == 0
    assert set(pair.events) == set(STAMP_EVENTS)


def test_events_reach_the_callback() -> None:
    seen: list[tuple[str, str]] = []
    pair: StampPairing[int] = StampPairing(max_jump=1.0, on_event=lambda k, t: seen.append((k, t)))
    pair.add_compass(reading(5 * S))
    pair.add_compass(reading(5 * S))
    assert seen and seen[0][0] == 'compass_repeated' and str(5 * S) in seen[0][1]
