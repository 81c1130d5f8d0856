"""Image stamp to ``/cmd_vel`` latency through the installed nodes (``ltmap bench --ros``).

Starts the installed ``simulate`` (the synthetic world at the camera rate) and ``repeat``
(following a taught map) executables as child processes and watches them from an in-process
node with its own Context: ``/odom`` (the simulator stamps it with the stamp of the image of
the same frame, so its stamps are the image stamps without receiving every image here),
``/cmd_vel`` (TwistStamped; the repeat node answers each image it processes with a command
carrying that image's stamp) and ``/repeat/state``. Latency is the receive time of the command
(the middleware's reception timestamp, else the callback's clock) minus the image stamp; an
image without a command of its stamp got none.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import os
from pathlib import Path
import subprocess
import sys
import threading
import time
from typing import Any, Callable, cast

from ltmap_ros.benchmarks import CommandLatency
from ltmap_ros.ros.processes import config_file, ProcessGroup, ros_args, wait_for

#: States in which the repeat node stops answering images.
_ENDED = ('arrived', 'lost', 'stopped')


@dataclass(frozen=True)
class LatencyRun:
    """What :func:`measure_command_latency` runs.

    :param map_path: the taught map the repeat node follows.
    :param camera_yaml: camera model of the simulator and the repeat node.
    :param seed: world and route seed of the simulator (the map's).
    :param route_kind: the simulator's route kind (the map's).
    :param route_length_m: the simulator's route length [m] (the map's).
    :param rate_hz: camera (and simulation) rate [Hz].
    :param seconds: how long the images are counted, from the first answer [s].
    :param log_dir: folder of the children's logs.
    :param startup_s: deadline for the nodes to start and the first answer [s].
    :param settle_s: images of the last ``settle_s`` [s] are not counted (their answers may
        still be on the way).
    :param repeat_overrides: extra repeat parameters.
    :param busy_cores: this many busy loops (``python -c 'while True: pass'``, at the
        default priority) run for the whole measurement: a machine with that many cores taken.
    """

    map_path: Path
    camera_yaml: Path
    seed: int
    route_kind: str
    route_length_m: float
    rate_hz: float = 10.0
    seconds: float = 30.0
    log_dir: Path = Path('bench_ros_logs')
    startup_s: float = 120.0
    settle_s: float = 1.0
    repeat_overrides: tuple[tuple[str, Any], ...] = ()
    busy_cores: int = 0


class _Probe:
    """The watching side: fills a :class:`CommandLatency` from /odom and /cmd_vel."""

    def __init__(self) -> None:
        from geometry_msgs.msg import TwistStamped
        from nav_msgs.msg import Odometry
        from std_msgs.msg import String

        from ltmap_ros.ros.conversions import time_ns
        from ltmap_ros.ros.qos import command_qos, latched_qos
        from ltmap_ros.ros.spinning import BackgroundSpinner

        self.tally = CommandLatency()
        self.lock = threading.Lock()
        self.state: dict[str, Any] = {}
        self.clock_receipts = 0     # commands without a middleware reception timestamp
        self._spinner = BackgroundSpinner(thread_name='ltmap-bench-ros')
        try:
            node = self._spinner.create_node('ltmap_bench_latency')
        except BaseException:
            self._spinner.close()
            raise

        def on_odom(msg: Odometry) -> None:
            with self.lock:
                self.tally.image(time_ns(msg.header.stamp))

        def on_command(msg: TwistStamped, info: Any) -> None:
            received = int(info.get('received_timestamp', 0)) if isinstance(info, dict) else 0
            with self.lock:
                if received <= 0:
                    self.clock_receipts += 1
                    received = time.time_ns()
                self.tally.command(time_ns(msg.header.stamp), received)

        def on_state(msg: String) -> None:
            with self.lock:
                self.state = json.loads(msg.data)

        node.create_subscription(Odometry, '/odom', on_odom, 50)
        # rclpy hands a callback of two parameters the message info too (typed for one)
        node.create_subscription(TwistStamped, '/cmd_vel', cast(Any, on_command),
                                 command_qos(100))
        node.create_subscription(String, '/repeat/state', on_state, latched_qos())
        self.spin_errors = self._spinner.spin_errors

    def close(self) -> None:
        self._spinner.close()


def measure_command_latency(run: LatencyRun,
                            progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run simulate + repeat and return the latency figures.

    :param run: what to run.
    :param progress: where progress lines go.
    :returns: ``rate_hz``, ``p50_ms``, ``p99_ms``, ``answered_fraction``, ``max_ms``,
        ``images``, ``answered``, ``seconds`` (of images counted), ``final_state`` (the repeat
        node's state at the end), ``reception_timestamps`` (True if every receive time is the
        middleware's), ``busy_cores``, and from the repeat node's ``~/state``: ``node``
        (``images`` it received, ``processed`` and ``superseded`` (dropped: a newer image
        overtook it) from the first answer to the end, and
        ``image_times``: p50 / p99 [ms] of the wait from an image's stamp to the start of its
        processing and of the processing itself, over its last 200 images).
    :raises RuntimeError: if a node exits early or no image is answered within ``startup_s``.
    """
    say = progress or (lambda _: None)
    env = {name: os.environ.get(name, value) for name, value in (
        ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'), ('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4'),
        ('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp'))}
    os.environ.update(env)    # the probe in this process joins the same graph
    busy = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
            for _ in range(run.busy_cores)]
    probe = _Probe()
    group = ProcessGroup(Path(run.log_dir), env)
    try:
        group.start('repeat', ros_args(config_file('repeat.yaml'), {
            'map_path': str(Path(run.map_path).resolve()),
            'camera_yaml': str(Path(run.camera_yaml).resolve()),
            'image_reliability': 'best_effort', 'stamped_cmd_vel': True, 'autostart': True,
            'prune_level': 0, 'max_entries': 0, **dict(run.repeat_overrides)}))
        if not wait_for(lambda: bool(probe.state), run.startup_s):
            raise RuntimeError(f'the repeat node did not start within {run.startup_s:.0f} s; '
                               f'see {run.log_dir}')
        simulate = group.start('simulate', ros_args(config_file('simulate.yaml'), {
            'seed': run.seed, 'route_kind': run.route_kind,
            'route_length_m': float(run.route_length_m),
            'camera_yaml': str(Path(run.camera_yaml).resolve()), 'start': 'route_start',
            'rate': float(run.rate_hz), 'stamped_cmd_vel': True,
            'image_reliability': 'best_effort'}))
        say(f'simulate at {run.rate_hz:g} Hz and repeat started; waiting for the first answer')

        def first_answer() -> int | None:
            with probe.lock:
                return next((s for s in probe.tally.stamps() if probe.tally.answered(s)), None)

        def alive() -> None:
            for process in list(group.processes):
                if not process.running():
                    raise RuntimeError(f'{process.name} exited (code '
                                       f'{process.process.returncode}); its log ends:\n'
                                       f'{process.tail(15)}')

        deadline = time.monotonic() + run.startup_s
        first = None
        while first is None:
            alive()
            if time.monotonic() > deadline:
                raise RuntimeError(f'no image answered within {run.startup_s:.0f} s; see '
                                   f'{run.log_dir}')
            time.sleep(0.1)
            first = first_answer()
        with probe.lock:
            at_first = dict(probe.state)
        say(f'first answer; counting images for {run.seconds:g} s')
        end = time.monotonic() + run.seconds
        while time.monotonic() < end:
            alive()
            with probe.lock:
                if probe.state.get('state') in _ENDED:
                    break
            time.sleep(0.1)
        with probe.lock:
            stamps = probe.tally.stamps()
            ended = probe.state.get('state') in _ENDED
        # while running, leave the answers of the last images time to arrive
        last = stamps[-1] - int(run.settle_s * 1e9)
        if not ended:
            time.sleep(run.settle_s)
        else:    # the image the node arrived (or got lost) on is the last one answered
            with probe.lock:
                answered = [s for s in probe.tally.stamps() if probe.tally.answered(s)]
            last = answered[-1]
        with probe.lock:
            figures = probe.tally.figures(first, last)
            state = dict(probe.state)
            clock_receipts = probe.clock_receipts
        group.stop(simulate)
    finally:
        group.stop_all()
        probe.close()
        for process in busy:
            process.kill()
            process.wait()
    figures.update({'rate_hz': float(run.rate_hz), 'seconds': 1e-9 * (last - first),
                    'final_state': state.get('state'),
                    'reception_timestamps': clock_receipts == 0,
                    'busy_cores': run.busy_cores,
                    'node': {'images': state.get('images', 0) - at_first.get('images', 0),
                             'processed': state.get('processed', 0) -
                             at_first.get('processed', 0),
                             'superseded': state.get('superseded', 0) -
                             at_first.get('superseded', 0),
                             'image_times': state.get('image_times', {})}})
    return figures


__all__ = ['LatencyRun', 'measure_command_latency']
