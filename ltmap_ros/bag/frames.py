"""Offline teaching input from a rosbag2 bag: images paired with the compass, in log-time order.

:func:`bag_frames` pairs every image with the latest odometry and IMU message before it (the
teach node pairs live messages the same way); :func:`teach_from_bag` feeds them to a
:class:`~ltmap_ros.teach.TeachSession`, which is what ``ltmap teach`` and the repeat-sim batch do.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from ltmap_ros.core.angles import yaw_from_quaternion
from ltmap_ros.core.errors import BagError


def bag_frames(bag: Any, image_topic: str, compass: str, odom_topic: str,
               imu_topic: str, *, expected_size: tuple[int, int] | None = None,
               skip_bad: bool = False) -> Iterator[tuple[np.ndarray, float, float | None,
                                                         np.ndarray | None]]:
    """Yield ``(gray image, stamp [s], compass yaw [rad] or None, position (3,) or None)``.

    Messages are read in log-time order; each image is paired with the latest odometry and IMU
    message logged at or before its log time (messages logged at the same time count as
    before it, whatever their order in the file). Images before the first compass message are
    skipped. The stamp is the image's log time (the teach node uses its receive time the same
    way). Images that do not decode raise :class:`BagError`, unless ``skip_bad``.

    :param bag: an open :class:`ltmap_ros.bag.reader.BagReader`.
    :param expected_size: ``(width, height)`` [px] of the camera: other images are refused
        before they are decoded.
    :param skip_bad: skip messages that do not decode and images that are refused, counting
        them in ``bag.last_read`` (see :meth:`~ltmap_ros.bag.reader.BagReader.damage`).
    """
    from ltmap_ros.bag.messages import (image_from_message, orientation_from_imu,
                                        pose_from_odometry)
    from ltmap_ros.core.errors import ImageMessageError

    if image_topic not in bag.topics:
        raise BagError(f'bag {bag.path if hasattr(bag, "path") else ""} has no topic '
                       f'{image_topic!r}; it has {sorted(bag.topics)}')
    wanted = [image_topic]
    if odom_topic in bag.topics:
        wanted.append(odom_topic)
    if compass == 'imu':
        if imu_topic not in bag.topics:
            raise BagError(f'compass imu needs topic {imu_topic!r}; the bag has '
                           f'{sorted(bag.topics)}')
        wanted.append(imu_topic)
    if compass == 'odometry' and odom_topic not in bag.topics:
        raise BagError(f'compass odometry needs topic {odom_topic!r}; the bag has '
                       f'{sorted(bag.topics)}')
    odom_yaw: float | None = None
    imu_yaw: float | None = None
    position: np.ndarray | None = None
    pending: Any = None   # the last image, emitted once every message of its log time is in

    def emit(msg: Any) -> Iterator[tuple[np.ndarray, float, float | None, np.ndarray | None]]:
        yaw = {'odometry': odom_yaw, 'imu': imu_yaw}.get(compass)
        if compass in ('odometry', 'imu') and yaw is None:
            return   # no compass yet: the frame cannot be aligned
        try:
            image = image_from_message(msg, expected_size=expected_size)
        except ImageMessageError as error:
            if not skip_bad:
                raise
            bag.last_read.reject(msg.topic, str(error))
            return
        yield image, msg.log_time_ns * 1e-9, yaw, None if position is None else position.copy()

    for msg in bag.messages(topics=wanted, skip_bad=skip_bad):
        if pending is not None and msg.log_time_ns > pending.log_time_ns:
            yield from emit(pending)
            pending = None
        if msg.topic == image_topic:
            if pending is not None:
                yield from emit(pending)
            pending = msg
        elif msg.topic == odom_topic:
            position, orientation = pose_from_odometry(msg)
            odom_yaw = yaw_from_quaternion(*(float(v) for v in orientation))
        elif msg.topic == imu_topic and compass == 'imu':
            imu_yaw = yaw_from_quaternion(*(float(v) for v in orientation_from_imu(msg)))
    if pending is not None:
        yield from emit(pending)


@dataclass
class BagDamage:
    """What a damaged bag cost the teaching (filled by :func:`teach_from_bag`).

    :param lines: one line per topic that lost messages (expected against read).
    :param skipped: messages skipped per topic (malformed, or images refused).
    :param problems: the reasons, in reading order.
    """

    lines: list[str] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)


def teach_from_bag(bag_path: str | Path, params: Any,
                   on_frame: Callable[[Any, int, Any], None] | None = None,
                   damage: BagDamage | None = None) -> Any:
    """Teach a map from the images of a bag; return the finished (and pruned) session.

    The session is built from ``params`` (camera YAML relative to the bag's folder), fed with
    :func:`bag_frames`, finished, and pruned to ``params.prune_level`` when it is set.

    :param bag_path: rosbag2 bag folder, ``.mcap`` or ``.db3`` file.
    :param params: the :class:`~ltmap_ros.teach.TeachParameters`.
    :param on_frame: called after every frame with ``(result of add_image, image count of the
        bag, session)``, e.g. for progress.
    Messages that do not decode, and images that do not fit the camera, are skipped and
    counted (in ``damage``), not fatal: a partly damaged bag still gives a map.

    :param damage: filled with what the bag lost, when given.
    :returns: the :class:`~ltmap_ros.teach.TeachSession`; save it with ``session.save(path)``.
    :raises BagError: when no image of ``params.image_topic`` could be used.
    """
    from ltmap_ros.bag.reader import BagReader
    from ltmap_ros.teach import TeachSession

    damage = BagDamage() if damage is None else damage
    session = TeachSession.from_parameters(params, beside=bag_path)
    camera = getattr(session.extractor, 'camera', None)
    size = None if camera is None else (int(camera.width), int(camera.height))
    with BagReader(bag_path) as bag:
        total = bag.topics[params.image_topic].count if params.image_topic in bag.topics else 0
        for image, stamp, yaw, position in bag_frames(bag, params.image_topic, params.compass,
                                                      params.odom_topic, params.imu_topic,
                                                      expected_size=size, skip_bad=True):
            result = session.add_image(image, stamp, yaw, position)
            if on_frame is not None:
                on_frame(result, total, session)
        damage.lines[:] = bag.damage()
        damage.skipped.update(bag.last_read.skipped)
        damage.problems[:] = list(bag.last_read.problems)
    if session.frames == 0:
        why = (f' ({damage.lines[0]}; the first: {damage.problems[0]})'
               if damage.lines and damage.problems else '')
        raise BagError(f'no image of {params.image_topic!r} could be used from '
                       f'{bag_path}{why}')
    session.finish()
    if params.prune_level:
        session.prune(params.prune_level)
    return session
