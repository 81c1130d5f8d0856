"""Synthetic rosbag2 bags: drive the route of a seeded synthetic world and record it.

::

    summary = write_synthetic_bag('out/sim', SyntheticBagConfig(seed=7), camera_yaml)

The bag is written with :class:`ltmap_ros.bag.writer.BagWriter`; ``ltmap make-bag`` is the
command, ``ltmap repeat-sim --seed S`` rebuilds the same world and route from the seed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
import math
from pathlib import Path
import shutil
from typing import Any, Callable

import numpy as np

from ltmap_ros.bag.writer import BagWriter
from ltmap_ros.core.errors import BagError, ConfigError

GRAVITY = 9.80665  # [m/s^2]: what an accelerometer at rest reads along +z


@dataclass(frozen=True)
class SyntheticBagConfig:
    """What :func:`write_synthetic_bag` records.

    :param seed: world and route seed (``ltmap repeat-sim --seed`` takes the same one)
    :param route_kind: ``'random'``, ``'straight'`` or ``'s_curve'`` (ignored with
        ``route_file``)
    :param route_file: CSV/YAML waypoint file instead of a generated route (or ``None``)
    :param length_m: route length [m], > 0 (a route file is cut to it when shorter is asked)
    :param rate_hz: camera rate [Hz], in (0, 200]
    :param state_rate_hz: /odom and /imu rate [Hz], in (0, 1000]
    :param speed_m_s: cruising speed along the route [m/s], in (0, 20]
    :param accel_m_s2: acceleration at the start and braking at the end [m/s^2], > 0
    :param compressed: record ``sensor_msgs/CompressedImage`` instead of ``Image``
    :param compression: ``'png'`` (lossless) or ``'jpeg'``
    :param camera_scale: resize the camera by this factor (small test bags), in (0, 1]
    :param max_frames: stop after this many camera frames (``None``: the whole route)
    :param start_time_ns: time of the first message [ns since the epoch]
    :param noise_std: image noise [gray levels] (``RenderOptions``)
    :param blur_sigma_px: optics blur [px] (``RenderOptions``)
    :param camera_height_m: camera centre above ``base_link`` [m]
    :param image_topic: topic of the images
    :param frame_id: ``header.frame_id`` of the images
    :param world: world kind, ``'street'`` or ``'indoor'`` (:func:`ltmap_ros.synth.world.
        world_config`; ``ltmap repeat-sim --world`` takes the same one)
    """

    seed: int = 0
    route_kind: str = 'random'
    route_file: str | None = None
    length_m: float = 100.0
    rate_hz: float = 10.0
    state_rate_hz: float = 50.0
    speed_m_s: float = 0.5
    accel_m_s2: float = 0.5
    compressed: bool = False
    compression: str = 'png'
    camera_scale: float = 1.0
    max_frames: int | None = None
    start_time_ns: int = 1_700_000_000_000_000_000
    noise_std: float = 2.0
    blur_sigma_px: float = 0.6
    camera_height_m: float = 0.8
    image_topic: str = '/camera/image_raw'
    frame_id: str = 'camera'
    world: str = 'street'

    def __post_init__(self) -> None:
        from ltmap_ros.synth.route import ROUTE_KINDS, check_range
        from ltmap_ros.synth.world import WORLD_KINDS
        if self.world not in WORLD_KINDS:
            raise ConfigError(f'world kind must be one of {WORLD_KINDS}, got {self.world!r}')
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f'seed must be an integer >= 0, got {self.seed!r}')
        if self.route_kind not in ROUTE_KINDS:
            raise ConfigError(f'route kind must be one of {ROUTE_KINDS}, got {self.route_kind!r}')
        check_range('length_m', self.length_m, 0.0, 1e5, low_open=True)
        check_range('rate_hz', self.rate_hz, 0.0, 200.0, low_open=True)
        check_range('state_rate_hz', self.state_rate_hz, 0.0, 1000.0, low_open=True)
        check_range('speed_m_s', self.speed_m_s, 0.0, 20.0, low_open=True)
        check_range('accel_m_s2', self.accel_m_s2, 0.0, 100.0, low_open=True)
        check_range('camera_scale', self.camera_scale, 0.0, 1.0, low_open=True)
        check_range('noise_std', self.noise_std, 0.0, 100.0)
        check_range('blur_sigma_px', self.blur_sigma_px, 0.0, 20.0)
        check_range('camera_height_m', self.camera_height_m, -100.0, 100.0)
        if self.compression not in ('png', 'jpeg'):
            raise ConfigError(f"compression must be 'png' or 'jpeg', got {self.compression!r}")
        if self.max_frames is not None and (isinstance(self.max_frames, bool) or not isinstance(
                self.max_frames, int) or self.max_frames < 1):
            raise ConfigError(f'max_frames must be an integer >= 1 or None, got '
                              f'{self.max_frames!r}')
        if not isinstance(self.start_time_ns, int) or self.start_time_ns < 0:
            raise ConfigError(f'start_time_ns must be an integer >= 0, got '
                              f'{self.start_time_ns!r}')


@dataclass(frozen=True)
class SyntheticBagSummary:
    """What was written.

    :param path: the bag folder
    :param frames: camera frames
    :param counts: messages per topic
    :param duration_s: time from the first to the last message [s]
    :param route_length_m: length of the route driven [m]
    :param distance_m: distance actually driven (less when ``max_frames`` cut it) [m]
    """

    path: Path
    frames: int
    counts: dict[str, int] = field(default_factory=dict)
    duration_s: float = 0.0
    route_length_m: float = 0.0
    distance_m: float = 0.0


def _profile(length: float, speed: float,
             accel: float) -> tuple[float, Callable[[float], tuple[float, float, float]]]:
    """Trapezoidal speed profile over ``length``: total time [s] and t -> (s, v, a)."""
    ramp = speed / accel
    ramp_distance = 0.5 * accel * ramp ** 2
    if 2 * ramp_distance > length:  # never reaches cruising speed: a triangle
        ramp = math.sqrt(length / accel)
        speed = accel * ramp
        ramp_distance = length / 2
    cruise = (length - 2 * ramp_distance) / speed
    total = 2 * ramp + cruise

    def state(t: float) -> tuple[float, float, float]:
        t = min(max(t, 0.0), total)
        if t < ramp:
            return 0.5 * accel * t * t, accel * t, accel
        if t <= ramp + cruise:
            return ramp_distance + speed * (t - ramp), speed, 0.0
        left = total - t
        return length - 0.5 * accel * left * left, accel * left, -accel

    return total, state


def write_synthetic_bag(out: str | Path, config: SyntheticBagConfig,
                        camera_yaml: str | Path,
                        progress: Callable[[int, int], None] | None = None
                        ) -> SyntheticBagSummary:
    """Drive the route of a seeded synthetic world and record it as a rosbag2 MCAP bag.

    Topics: ``config.image_topic`` (``sensor_msgs/Image`` mono8 or ``CompressedImage``, frame
    ``config.frame_id``), ``/odom`` (``nav_msgs/Odometry``: ground truth ``odom`` ->
    ``base_link`` with the body twist) and ``/imu`` (``sensor_msgs/Imu``: orientation, angular
    velocity, specific force), at their rates, with log time = header time. The camera YAML is
    copied beside the bag as ``camera.yaml`` (resized when ``camera_scale`` < 1), and
    ``synthetic.yaml`` records the config.

    :param out: bag folder to create (must not exist)
    :param config: what to record
    :param camera_yaml: camera model file (e.g. ``config/camera_catadioptric.yaml``)
    :param progress: called as ``progress(frames_done, frames_total)``
    :returns: what was written
    :raises BagError: ``out`` exists, or writing fails
    :raises ConfigError: a bad route file or config
    :raises CameraModelError: a bad camera YAML
    """
    import yaml

    from ltmap_ros.bag import messages
    from ltmap_ros.synth.render import Renderer, RenderOptions
    from ltmap_ros.synth.route import RouteConfig, load_route
    from ltmap_ros.synth.world import World, world_config
    from ltmap_ros.vision.camera import camera_to_dict, load_camera

    out = Path(out)
    if out.exists():
        raise BagError(f'{out} exists already; refusing to overwrite it (remove it or choose '
                       'another --out)')
    camera = load_camera(camera_yaml)
    if config.camera_scale != 1.0:
        camera = camera.scaled(config.camera_scale)
    if config.route_file:
        route = load_route(config.route_file)
        if route.length > config.length_m:
            route = load_route(config.route_file, length_m=config.length_m)
        world = World.from_seed(config.seed, world_config(config.world), route=route)
    else:
        world = World.from_seed(config.seed, world_config(config.world), RouteConfig(
            kind=config.route_kind, length_m=config.length_m))
    route = world.route
    renderer = Renderer(world, camera, RenderOptions(
        camera_offset_m=(0.0, 0.0, config.camera_height_m), noise_std=config.noise_std,
        blur_sigma_px=config.blur_sigma_px, seed=config.seed))
    total, state = _profile(route.length, config.speed_m_s, config.accel_m_s2)
    frame_count = int(math.floor(total * config.rate_hz + 1e-9)) + 1
    if config.max_frames is not None:
        frame_count = min(frame_count, config.max_frames)
    end_time = (frame_count - 1) / config.rate_hz
    state_count = int(math.floor(end_time * config.state_rate_hz + 1e-9)) + 1
    image_type = messages.COMPRESSED_IMAGE if config.compressed else messages.IMAGE
    custom = {'ltmap_ros.synthetic.seed': str(config.seed),
              'ltmap_ros.synthetic.route': config.route_file or config.route_kind,
              'ltmap_ros.synthetic.length_m': f'{route.length:.6f}',
              'ltmap_ros.synthetic.world': config.world}
    base_ns = config.start_time_ns

    def pose_and_motion(t: float) -> tuple[Any, float, float, float]:
        s, v, a = state(t)
        pose = route.pose_at(s)
        # yaw rate = curvature x speed, from the heading's slope along the route
        ds = 0.05
        curvature = (route.heading_at(min(s + ds, route.length))
                     - route.heading_at(max(s - ds, 0.0))) / max(
            min(s + ds, route.length) - max(s - ds, 0.0), 1e-9)
        return pose, v, v * curvature, a

    with BagWriter(out, custom_data=custom) as writer:
        writer.add_topic(config.image_topic, image_type)
        writer.add_topic('/odom', messages.ODOMETRY)
        writer.add_topic('/imu', messages.IMU)
        events = [(round(i / config.rate_hz * 1e9), 0, i) for i in range(frame_count)]
        events += [(round(i / config.state_rate_hz * 1e9), 1, i) for i in range(state_count)]
        events.sort()
        frames = 0
        distance = 0.0
        for offset_ns, kind, _ in events:
            stamp = base_ns + offset_ns
            t = offset_ns * 1e-9
            pose, v, omega, a = pose_and_motion(t)
            if kind == 0:
                image = renderer.render(pose).image
                if config.compressed:
                    message = messages.compressed_image_message(image, stamp, config.frame_id,
                                                                config.compression)
                else:
                    message = messages.image_message(image, stamp, config.frame_id)
                writer.write(config.image_topic, stamp, messages.serialize(message))
                frames += 1
                distance = state(t)[0]
                if progress is not None:
                    progress(frames, frame_count)
            else:
                quaternion = pose.quaternion
                writer.write('/odom', stamp, messages.serialize(messages.odometry_message(
                    stamp, pose.position, quaternion, (v, 0.0, 0.0), (0.0, 0.0, omega),
                    pose_covariance=np.diag([1e-6] * 6).reshape(-1),
                    twist_covariance=np.diag([1e-6] * 6).reshape(-1))))
                writer.write('/imu', stamp, messages.serialize(messages.imu_message(
                    stamp, quaternion, (0.0, 0.0, omega), (a, v * omega, GRAVITY),
                    orientation_covariance=np.diag([1e-6] * 3).reshape(-1),
                    angular_velocity_covariance=np.diag([1e-6] * 3).reshape(-1),
                    linear_acceleration_covariance=np.diag([1e-4] * 3).reshape(-1))))
        counts = dict(writer.counts)
    if config.camera_scale == 1.0:
        shutil.copyfile(camera_yaml, out / 'camera.yaml')
    else:
        (out / 'camera.yaml').write_text(
            f'# camera of this bag: {Path(camera_yaml).name} scaled by {config.camera_scale}\n'
            + yaml.safe_dump(camera_to_dict(camera), sort_keys=False))
    (out / 'synthetic.yaml').write_text(
        '# how this bag was made: ltmap make-bag (ltmap_ros.synth.bag.write_synthetic_bag)\n'
        + yaml.safe_dump({**asdict(config), 'camera_yaml': str(camera_yaml),
                          'route_length_m': float(route.length)}, sort_keys=False))
    return SyntheticBagSummary(path=out, frames=frames, counts=counts, duration_s=end_time,
                               route_length_m=float(route.length), distance_m=float(distance))
