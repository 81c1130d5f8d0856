"""Fault injection for the nodes (issue 12): bags with bad messages, teach killed while saving.

Used by ``test_faults_ros_soak.py`` and ``test_faults_ros_kill.py``, and runnable for the long
forms (from the worktree root, after ``colcon build`` and ``source install/setup.bash``)::

    python test/faults_ros_support.py kill --kills 200        # SIGKILL teach while it saves
    python test/faults_ros_support.py soak --minutes 5        # bad messages into teach+repeat

Each prints one JSON summary line and exits non-zero if a check failed.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
import json
import math
from pathlib import Path
import random
import shutil
import sys
import tempfile
import time
from typing import Any, Iterator

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ltmap_ros.bag.reader import BagReader
from ltmap_ros.bag.writer import BagWriter
from ltmap_ros.cli import main as ltmap
from ltmap_ros.core.errors import MapFormatError
from ltmap_ros.core.tree import LandmarkTree
from ltmap_ros.ros.conversions import parse_json_message
from ltmap_ros.ros.qos import latched_qos
from ltmap_ros.ros.teach_node import image_qos
from ros_support import Collector, config_file, NodeProcess, ros_args, RosTestContext, wait_for

# small images and ORB patches to match them, as the node tests use
SMALL = {'orb_n_features': 300, 'orb_edge_threshold': 15, 'orb_patch_size': 15}
IMAGES, ODOM = '/camera/image_raw', '/odom'
S = 1_000_000_000


def make_bag(folder: Path, length_m: float = 8.0, seed: int = 4) -> Path:
    """Write a generated bag (straight route, half-size camera, 2.5 Hz) and return it."""
    bag = folder / 'clean'
    assert ltmap(['make-bag', '--out', str(bag), '--seed', str(seed), '--route', 'straight',
                  '--length-m', str(length_m), '--rate', '2.5', '--scale', '0.5',
                  '--quiet']) == 0
    return bag


def teach_offline(bag: Path, out: Path) -> Path:
    """Teach ``bag`` with ``ltmap teach`` (the reference map) and return the map."""
    assert ltmap(['teach', str(bag), '--out', str(out), '--quiet',
                  *[f'-p{name}:={value}' for name, value in SMALL.items()]]) == 0
    return out


# ------------------------------------------------------------------ bags with bad messages

@dataclass
class Injected:
    """What a faulty bag holds beyond the clean one, as the teach node must count it.

    :param bad_images: images that cannot be read (data shorter than the header says).
    :param bad_compass: odometry messages with a non-finite orientation.
    :param stamp_faults: ``{StampPairing event: count}`` the teach node must report.
    :param unpaired: images with no compass reading of their time (``no_compass``).
    """

    bad_images: int = 0
    bad_compass: int = 0
    stamp_faults: dict[str, int] = field(default_factory=dict)
    unpaired: int = 0

    def add(self, **counts: int) -> None:
        for key, count in counts.items():
            self.stamp_faults[key] = self.stamp_faults.get(key, 0) + count


def _stamped(msg: Any, stamp_ns: int) -> Any:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), S)
    return msg


def _stamp(msg: Any) -> int:
    return msg.header.stamp.sec * S + msg.header.stamp.nanosec


def make_faulty_bag(clean: Path, out: Path) -> Injected:
    """Copy ``clean`` (its images and odometry) to ``out`` with bad messages of every class.

    Each fault is an extra message 1 ms (log time) after a clean one, at its own point of the
    route, so the clean messages all remain: teaching the faulty bag must give the clean map.
    Faults: an image with missing pixels; odometry with a NaN orientation; odometry stamped
    11 days ahead; one repeating the previous stamp; one 0.5 s in the past (out of order);
    one 100 s in the past; an image stamped an hour ahead (another clock); an image repeating
    the previous image's stamp.

    :param clean: the clean bag (``camera.yaml`` beside it is copied).
    :param out: the bag folder to write (must not exist).
    :returns: what was injected.
    """
    with BagReader(clean) as reader:
        raws = list(reader.messages(topics=[IMAGES, ODOM]))
    images = [i for i, raw in enumerate(raws) if raw.topic == IMAGES]
    odoms = [i for i, raw in enumerate(raws) if raw.topic == ODOM]
    injected = Injected()
    extra: dict[int, list[tuple[str, bytes]]] = {}

    def after(index: int, topic: str, msg: Any) -> None:
        extra.setdefault(index, []).append((topic, serialize_message(msg)))

    def odom(index: int) -> Odometry:
        return deserialize_message(raws[index].data, Odometry)

    def image(index: int) -> Image:
        return deserialize_message(raws[index].data, Image)

    n = len(raws)
    at = [odoms[min(len(odoms) - 1, max(0, round(len(odoms) * f)))]
          for f in (0.15, 0.25, 0.35, 0.45, 0.55, 0.65)]
    broken = image(images[len(images) // 5])
    broken.data = bytes(broken.data)[: len(broken.data) // 2]        # half the pixels missing
    after(images[len(images) // 5], IMAGES, broken)
    injected.bad_images += 1
    nan = odom(at[0])
    nan.pose.pose.orientation.z = math.nan
    after(at[0], ODOM, nan)
    injected.bad_compass += 1
    future = odom(at[1])
    after(at[1], ODOM, _stamped(future, _stamp(future) + 10 ** 6 * S))
    injected.add(compass_jump_forward=1)
    after(at[2], ODOM, odom(at[2]))                                   # the same stamp again
    injected.add(compass_repeated=1)
    late = odom(at[3])
    after(at[3], ODOM, _stamped(late, _stamp(late) - S // 2))
    injected.add(compass_out_of_order=1)
    past = odom(at[4])
    after(at[4], ODOM, _stamped(past, _stamp(past) - 100 * S))
    injected.add(compass_jump_backward=1)
    other_clock = image(images[len(images) * 3 // 5])
    after(images[len(images) * 3 // 5], IMAGES,
          _stamped(other_clock, _stamp(other_clock) + 3600 * S))
    # against the previous image: a jump forwards; against the odometry: another clock (no
    # reading, not taught); the next image is then older than it
    injected.add(image_jump_forward=1, clock_mismatch=1, image_backward=1)
    injected.unpaired += 1
    after(images[len(images) * 4 // 5], IMAGES, image(images[len(images) * 4 // 5]))
    injected.add(image_repeated=1)
    with BagWriter(out) as writer:
        writer.add_topic(IMAGES, 'sensor_msgs/msg/Image')
        writer.add_topic(ODOM, 'nav_msgs/msg/Odometry')
        for i in range(n):
            writer.write(raws[i].topic, raws[i].log_time_ns, raws[i].data)
            for k, (topic, data) in enumerate(extra.get(i, [])):
                writer.write(topic, raws[i].log_time_ns + (k + 1) * 1_000_000, data)
    shutil.copy(clean / 'camera.yaml', out / 'camera.yaml')
    return injected


# ----------------------------------------------------------------------------- diagnostics

def diagnostic_values(collector: Collector, name: str) -> dict[str, str] | None:
    """Return the values of the latest /diagnostics status named ``name``, or None."""
    for msg in reversed(collector.messages):
        for status in msg.status:
            if status.name == name:
                return {kv.key: kv.value for kv in status.values}
    return None


def stamp_counts(values: dict[str, str]) -> dict[str, int]:
    """Return the non-zero ``stamp_faults.*`` counts of diagnostic values."""
    prefix = 'stamp_faults.'
    return {key[len(prefix):]: int(value) for key, value in values.items()
            if key.startswith(prefix) and int(value)}


class LastSeen:
    """Subscribes to a topic; keeps the latest message and when it came (monotonic [s])."""

    def __init__(self, node: Any, msg_type: Any, topic: str, qos: Any) -> None:
        self.message: Any = None
        self.when = -math.inf
        self.subscription = node.create_subscription(msg_type, topic, self._on_message, qos)

    def _on_message(self, msg: Any) -> None:
        self.message, self.when = msg, time.monotonic()

    def state(self) -> dict[str, Any] | None:
        """Return the latest message as JSON state, or None."""
        return None if self.message is None else parse_json_message(self.message)

    def age(self) -> float:
        """Return how long ago the latest message came [s] (inf: none yet)."""
        return time.monotonic() - self.when


@dataclass
class SoakResult:
    """What a soak run saw (see :func:`soak`)."""

    seconds: float
    passes: int
    teach: dict[str, str]
    repeat: dict[str, str]
    teach_alive: bool
    repeat_alive: bool
    teach_state_age_s: float
    repeat_state_age_s: float
    teach_map: Path
    outputs: dict[str, str]
    images_per_pass: int = 0


def soak(folder: Path, bag: Path, reference: Path, seconds: float, rate: float = 2.0,
         min_passes: int = 1) -> SoakResult:
    """Replay ``bag`` into teach and repeat processes, pass after pass, for ``seconds``.

    One replay process per pass (each waits for the four subscriptions), so every pass is
    played whole; each pass after the first starts with the bag's clock going back.

    :param folder: for logs and the taught map.
    :param bag: the faulty bag (:func:`make_faulty_bag`).
    :param reference: the map repeat follows (taught offline from the clean bag).
    :param seconds: play passes until this much time has passed [s] (at least one pass).
    :param rate: replay speed factor.
    :param min_passes: play at least this many passes.
    :returns: the last /diagnostics values of each node, liveness and ~/state ages.
    """
    camera = bag / 'camera.yaml'
    taught = folder / 'soak.ltmap'
    teach_args = ros_args(config_file('teach.yaml'), {
        'map_path': str(taught), 'camera_yaml': str(camera), 'image_reliability': 'reliable',
        **{k: str(v) for k, v in SMALL.items()}})
    repeat_args = ros_args(config_file('repeat.yaml'), {
        'map_path': str(reference), 'camera_yaml': str(camera),
        **{k: str(v) for k, v in SMALL.items()}})
    replay_args = ros_args(config_file('replay.yaml'), {
        'bag': str(bag), 'rate': str(float(rate)), 'qos_depth': '0',
        'topics': f"['{IMAGES}', '{ODOM}']", 'wait_for_subscribers': '4'})
    per_pass = sum(1 for _ in _images_of(bag))
    passes = 0
    with RosTestContext() as ros:
        helper = ros.node('soak_probe')
        diagnostics = Collector(helper, DiagnosticArray, '/diagnostics', 100)
        teach_state = LastSeen(helper, String, '/teach/state', latched_qos())
        repeat_state = LastSeen(helper, String, '/repeat/state', latched_qos())
        started = time.monotonic()
        with NodeProcess('teach', teach_args, folder) as teach, \
                NodeProcess('repeat', repeat_args, folder) as repeat:
            while True:
                replay_state = LastSeen(helper, String, '/replay/state', latched_qos())
                with NodeProcess('replay', replay_args, folder,
                                 log_name=f'replay_{passes % 2}') as replay:
                    wait_for(lambda: (replay_state.state() or {}).get('state') == 'finished'
                             or not replay.running(), seconds + 600.0)
                    replay.stop()
                # its subscription stays: destroying it under the spinning executor races
                passes += 1

                # teach gets every message (reliable): wait until it has read them all
                def all_read() -> bool:
                    state = teach_state.state() or {}
                    # ``images`` counts every decoded image, repeated stamps included
                    return (state.get('images', 0) + state.get('bad_images', 0)
                            >= per_pass * passes)
                wait_for(all_read, 120.0)
                if (time.monotonic() - started >= seconds and passes >= min_passes) or \
                        not (teach.running() and repeat.running()):
                    break
            time.sleep(2.5)      # two more refreshes of ~/state and /diagnostics (1 Hz)
            teach_age, repeat_age = teach_state.age(), repeat_state.age()
            teach_alive, repeat_alive = teach.running(), repeat.running()
            teach.stop()
            repeat.stop()
        outputs = {p.name: p.output() for p in (teach, repeat)}
    return SoakResult(
        seconds=time.monotonic() - started, passes=passes,
        teach=diagnostic_values(diagnostics, 'teach: teaching') or {},
        repeat=diagnostic_values(diagnostics, 'repeat: route following') or {},
        teach_alive=teach_alive, repeat_alive=repeat_alive, teach_state_age_s=teach_age,
        repeat_state_age_s=repeat_age, teach_map=taught, outputs=outputs,
        images_per_pass=per_pass)


def _images_of(bag: Path) -> Iterator[Any]:
    with BagReader(bag) as reader:
        yield from reader.messages(topics=[IMAGES])


# --------------------------------------------------------------- SIGKILL while saving

@dataclass
class KillResult:
    """What :func:`kill_teach_while_saving` saw."""

    kills: int
    saves_before_kill: list[int]
    viewframes_seen: list[int]
    failures: list[str]
    in_write: int = 0       # kills that left a temporary file: they landed inside a write
    undelivered: list[str] = field(default_factory=list)  # attempts whose images never came


def kill_teach_while_saving(folder: Path, bag: Path, kills: int, seed: int = 0,
                            window_s: float = 0.3) -> KillResult:
    """SIGKILL teach processes at random moments while they save, ``kills`` times.

    Each process teaches a different number of the bag's first images (compass none; an
    attempt whose images never arrive is not a kill, see ``undelivered``), then
    is asked to save on ``~/save_map`` again and again and is killed a random time (within
    ``window_s``) after its first save; after each kill the map at ``map_path`` must load and
    hold the viewframes of the map saved before (the old one) or of this process (the new).

    :param folder: logs and the map.
    :param bag: a generated bag.
    :param kills: how many processes to kill.
    :param seed: of the random kill times and image counts.
    :param window_s: kill times are drawn uniformly in [0, window_s] after the first save [s].
    :returns: what was seen; ``failures`` lists every map that was neither old nor new.
    """
    rng = random.Random(seed)
    messages = [deserialize_message(raw.data, Image) for raw in _images_of(bag)]
    path = folder / 'killed.ltmap'
    result = KillResult(0, [], [], [])
    old: int | None = None
    with RosTestContext() as ros:
        helper = ros.node('kill_probe')
        save = helper.create_client(Trigger, '/teach/save_map')
        attempt = 0
        while result.kills < kills and attempt < 2 * kills:
            attempt += 1
            k = result.kills
            count = rng.randint(2, min(8, len(messages)))
            # a topic of its own: a killed subscriber stays matched until its lease expires
            topic = f'/kill_{attempt}/image'
            args = ros_args(parameters={'map_path': str(path), 'compass': 'none',
                                        'camera_yaml': str(bag / 'camera.yaml'),
                                        'image_topic': topic, 'image_reliability': 'reliable',
                                        **SMALL})
            # the publisher and the subscription are never destroyed: destroying either while
            # the background executor waits on it (a publisher's QoS event handlers are in its
            # wait set) races: InvalidHandle in the spin thread, seen once for each
            publisher = helper.create_publisher(Image, topic, image_qos('reliable'))
            states = Collector(helper, String, '/teach/state', latched_qos())
            new = _teach_save_and_kill(ros, helper, save, publisher, states, args, folder,
                                       messages[:count], rng.uniform(0.0, window_s),
                                       f'teach_{k % 3}', result, attempt)
            if new is None:
                continue
            leftovers = [f for f in folder.glob(f'.{path.name}.*') if f.is_file()]
            result.in_write += bool(leftovers)
            for leftover in leftovers:
                leftover.unlink()
            try:
                seen = LandmarkTree.load(path).stats().viewframes
            except (MapFormatError, OSError) as error:
                result.failures.append(f'kill {k}: the map does not load: {error}')
                continue
            result.viewframes_seen.append(seen)
            if seen not in (old, new):
                result.failures.append(f'kill {k}: {seen} viewframes: neither old ({old}) nor '
                                       f'new ({new})')
            old = seen
    return result


def _teach_save_and_kill(ros: RosTestContext, helper: Any, save: Any, publisher: Any,
                         states: Collector, args: list[str], folder: Path, messages: list[Any],
                         delay_s: float, log_name: str, result: KillResult,
                         attempt: int) -> int | None:
    """Start teach, teach ``messages``, save, save again and again, SIGKILL it.

    :returns: the viewframes of its map (the new one), or None if it was killed before its
        first save (nothing to check: the images never came, or the first save failed).
    """
    with NodeProcess('teach', args, folder, log_name=log_name) as teach:
        try:
            if not wait_for(lambda: publisher.get_subscription_count() > 0, 60.0):
                result.failures.append(f'attempt {attempt}: teach never subscribed: '
                                       f'{teach.tail()}')
                return None
            for msg in messages:
                publisher.publish(msg)
            if states.wait_until(lambda m: parse_json_message(m)['frames'] == len(messages),
                                 20.0) is None:
                # the images never arrived (seen 3 times in 50 under load): not a kill
                last = states.last()
                result.undelivered.append(f'attempt {attempt}: {len(states)} states, last '
                                          f'{None if last is None else last.data}')
                return None
            assert save.wait_for_service(timeout_sec=60.0)
            first = save.call_async(Trigger.Request())
            if not ros.wait_for_future(first, 60.0) or not first.result().success:
                result.failures.append(f'attempt {attempt}: the first save failed: '
                                       f'{teach.tail()}')
                return None
            saved = states.wait_until(lambda m: parse_json_message(m)['saved'] is not None,
                                      10.0)
            if saved is None:
                result.failures.append(f'attempt {attempt}: no state after the first save')
                return None
            # saves back to back, killed at a random moment among them
            calls, until = 0, time.monotonic() + delay_s
            while time.monotonic() < until:
                save.call_async(Trigger.Request())
                calls += 1
                time.sleep(0.002)
            teach.process.kill()
            teach.process.wait(timeout=30.0)
            result.kills += 1
            result.saves_before_kill.append(calls)
            return int(parse_json_message(saved)['viewframes'])
        finally:
            if teach.running():      # never a SIGINT: its shutdown save would change the map
                teach.process.kill()
                teach.process.wait(timeout=30.0)


# ------------------------------------------------------------------------------ the CLI

def main(argv: list[str] | None = None) -> int:
    """Run the long forms; print one JSON line; exit 1 if a check failed."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    kill = sub.add_parser('kill', help='SIGKILL teach at random moments while it saves')
    kill.add_argument('--kills', type=int, default=50)
    kill.add_argument('--seed', type=int, default=0)
    soak_cmd = sub.add_parser('soak', help='replay a bag with bad messages into teach+repeat')
    soak_cmd.add_argument('--minutes', type=float, default=3.0)
    soak_cmd.add_argument('--rate', type=float, default=2.0)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix='ltmap-faults-') as tmp:
        folder = Path(tmp)
        clean = make_bag(folder, length_m=3.0 if args.command == 'kill' else 8.0)
        if args.command == 'kill':
            killed = kill_teach_while_saving(folder, clean, args.kills, args.seed)
            print(json.dumps({'kills': killed.kills, 'in_write': killed.in_write,
                              'undelivered': len(killed.undelivered),
                              'failures': killed.failures,
                              'viewframes_seen': sorted(set(killed.viewframes_seen))}))
            return 1 if killed.failures or killed.kills < args.kills else 0
        faulty = folder / 'faulty'
        injected = make_faulty_bag(clean, faulty)
        reference = teach_offline(clean, folder / 'reference.ltmap')
        result = soak(folder, faulty, reference, args.minutes * 60.0, args.rate)
        problems = soak_problems(result, injected)
        print(json.dumps({'seconds': round(result.seconds, 1), 'passes': result.passes,
                          'teach': {k: v for k, v in result.teach.items()
                                    if k.startswith(('bad_', 'stamp_', 'no_compass'))},
                          'repeat': {k: v for k, v in result.repeat.items()
                                     if k.startswith(('bad_', 'stamp_'))},
                          'problems': problems}))
        return 1 if problems else 0


def soak_problems(result: SoakResult, injected: Injected) -> list[str]:
    """Return what a soak run got wrong: dead nodes, stale state, bad messages not counted.

    The bag is played ``result.passes`` times; every pass but the first also starts with the
    clock going back (one compass reset, its jump backwards, an image from the past).
    """
    problems = []
    for name, alive, age in (('teach', result.teach_alive, result.teach_state_age_s),
                             ('repeat', result.repeat_alive, result.repeat_state_age_s)):
        if not alive:
            problems.append(f'{name} died: {result.outputs[name][-2000:]}')
        if not age < 3.0:
            problems.append(f'{name} ~/state is {age:.1f} s old')
    loops = result.passes
    teach, repeat = result.teach, result.repeat
    if not teach or not repeat:
        return problems + [f'no /diagnostics from teach ({bool(teach)}) or repeat '
                           f'({bool(repeat)})']
    expected = {kind: count * loops for kind, count in injected.stamp_faults.items()}
    for kind in ('compass_resets', 'compass_jump_backward', 'image_backward'):
        expected[kind] = expected.get(kind, 0) + (loops - 1)
    checks = [('teach', 'bad_images', int(teach['bad_images']), injected.bad_images * loops),
              ('teach', 'bad_compass', int(teach['bad_compass']), injected.bad_compass * loops),
              ('teach', 'no_compass', int(teach['no_compass']), injected.unpaired * loops),
              ('teach', 'stamp_faults', stamp_counts(teach), expected)]
    # repeat takes the freshest image only (best effort, depth 1) and odometry best effort:
    # on a loaded machine it may never see some messages, bad ones included. Its counts must
    # be exact when it saw every image; else nothing it counts may exceed what was injected
    # (a dropped or reordered odometry message is then counted as out of order).
    faults = stamp_counts(repeat)
    # ``images`` counts every decoded image, those with a repeated stamp too
    seen = int(repeat.get('images', 0)) + int(repeat.get('bad_images', 0))
    if seen >= result.images_per_pass * loops:
        # every image seen: its image faults exactly; its odometry is best effort too, so a
        # compass fault may be lost or a late reading counted out of order (never more)
        image_kinds = {k: v for k, v in faults.items() if not k.startswith('compass_')}
        checks += [('repeat', 'bad_images', int(repeat['bad_images']),
                    injected.bad_images * loops),
                   ('repeat', 'image stamp_faults', image_kinds,
                    {k: v for k, v in expected.items() if not k.startswith('compass_')})]
        over = {k: v for k, v in faults.items() if k.startswith('compass_')
                and k != 'compass_out_of_order' and v > expected.get(k, 0)}
        if over:
            problems.append(f'repeat counted more compass faults than injected: {over}')
    else:
        over = {kind: count for kind, count in faults.items()
                if kind != 'compass_out_of_order' and count > expected.get(kind, 0)}
        if over or int(repeat['bad_images']) > injected.bad_images * loops or not faults:
            problems.append(f'repeat (saw {seen} of {result.images_per_pass * loops} images) '
                            f'counted {faults}, bad_images {repeat["bad_images"]}; injected '
                            f'{expected}, bad_images {injected.bad_images * loops}')
    for node, key, got, wanted in checks:
        if got != wanted:
            problems.append(f'{node} {key}: {got}, injected {wanted}')
    # repeat also counts the image from another clock as one without a compass reading
    if seen >= result.images_per_pass * loops and \
            int(repeat['bad_compass']) < (injected.bad_compass + injected.unpaired) * loops:
        problems.append(f'repeat bad_compass: {repeat["bad_compass"]}, injected '
                        f'{(injected.bad_compass + injected.unpaired) * loops}')
    return problems


if __name__ == '__main__':
    sys.exit(main())
