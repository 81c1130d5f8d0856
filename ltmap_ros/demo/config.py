"""The settings of the demo: what it drives, and its deadlines."""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

from ltmap_ros.core.errors import ConfigError

IMAGE_TOPIC = '/camera/image_raw'
ODOM_TOPIC = '/odom'
TERMINAL_REPEAT_STATES = ('arrived', 'lost')


@dataclass(frozen=True)
class DemoConfig:
    """What the demo drives, and its deadlines.

    :param seed: world and route seed (``ltmap make-bag --seed``), >= 0.
    :param world: world kind (``ltmap make-bag --world``): ``street`` or ``indoor``.
    :param length_m: route length [m], in [2, 1000].
    :param camera_scale: the default catadioptric camera (640x640) is resized by this, in
        (0, 1]; 0.5 renders 320x320 images.
    :param rate_hz: camera rate of the bag and of the simulator [Hz], in [1, 30].
    :param speed_m_s: teach speed of the bag [m/s], in (0, 2].
    :param replay_rate: replay speed factor (teach queues what it cannot follow at once:
        the image QoS is reliable, so nothing is dropped), in (0, 20].
    :param prune_level: tree level the repeated map is pruned to (root 0); 0 keeps the whole
        map; -1 picks the shallowest level keeping at least ``keep_fraction`` of the entries.
    :param keep_fraction: with ``prune_level`` -1, the share of entries the pruned map keeps at
        least, in (0, 1].
    :param budget_fraction: the repeated map is then cut to at most this share of the taught
        map's entries the way the repeat node's default ``budget_strategy`` (``mixed``) does:
        whole viewframes forgotten evenly along the route (the first and the last are kept),
        then landmarks of every leaf; in [0, 1]; 0 or 1: no budget.
    :param level_run: also teach the bag with the ``level_params`` overlay and repeat that map
        cut by the overlay's ``prune_level`` (the paper's level pruning), forwards and home,
        after the legs above; its legs count to the demo's success.
    :param level_params: the overlay parameter file of the level run (sections ``teach`` and
        ``repeat``, given after ``teach.yaml`` / ``repeat.yaml``); empty: the installed
        ``config/demo_pruned.yaml``.
    :param repeat_speed_m_s: speed limit of the repeat node [m/s], in (0, 2].
    :param goal_tolerance_m: a leg succeeds when ``repeat`` says arrived and ``/odom`` is within
        this distance of the goal viewframe's taught position [m], > 0.
    :param time_factor: a repeat leg gives up after this times the route length over the
        repeat speed (plus ``turn_allowance_s``), in [1, 100].
    :param turn_allowance_s: added to each leg's deadline (turning round, localising) [s], >= 0.
    :param startup_timeout_s: deadline for a node to come up (its first ``~/state``) [s], > 0.
    :param stop_timeout_s: time a node gets after SIGINT before SIGTERM [s], > 0.
    :param domain_id: ROS_DOMAIN_ID of the nodes and the observer, in [0, 232].
    :param progress_period_s: how often a waiting stage prints its progress [s], > 0.
    """

    seed: int = 1
    world: str = 'street'
    length_m: float = 15.0
    camera_scale: float = 0.5
    rate_hz: float = 5.0
    speed_m_s: float = 0.5
    replay_rate: float = 2.0
    prune_level: int = 0
    keep_fraction: float = 0.8
    budget_fraction: float = 0.35
    level_run: bool = True
    level_params: str = ''
    repeat_speed_m_s: float = 0.5
    goal_tolerance_m: float = 0.5
    time_factor: float = 3.0
    turn_allowance_s: float = 30.0
    startup_timeout_s: float = 60.0
    stop_timeout_s: float = 20.0
    domain_id: int = 0
    progress_period_s: float = 5.0

    def __post_init__(self) -> None:
        def check(name: str, ok: bool, allowed: str) -> None:
            if not ok:
                raise ConfigError(f'demo {name} is {getattr(self, name)!r}; allowed: {allowed}')

        finite = {name: isinstance(getattr(self, name), (int, float))
                  and math.isfinite(getattr(self, name)) for name in (
                      'length_m', 'camera_scale', 'rate_hz', 'speed_m_s', 'replay_rate',
                      'keep_fraction', 'budget_fraction', 'repeat_speed_m_s', 'goal_tolerance_m',
                      'time_factor',
                      'turn_allowance_s', 'startup_timeout_s', 'stop_timeout_s',
                      'progress_period_s')}
        check('seed', isinstance(self.seed, int) and self.seed >= 0, 'an integer >= 0')
        check('world', self.world in ('street', 'indoor'), 'street or indoor')
        check('length_m', finite['length_m'] and 2.0 <= self.length_m <= 1000.0, '[2, 1000] m')
        check('camera_scale', finite['camera_scale'] and 0.0 < self.camera_scale <= 1.0,
              '(0, 1]')
        check('rate_hz', finite['rate_hz'] and 1.0 <= self.rate_hz <= 30.0, '[1, 30] Hz')
        check('speed_m_s', finite['speed_m_s'] and 0.0 < self.speed_m_s <= 2.0, '(0, 2] m/s')
        check('replay_rate', finite['replay_rate'] and 0.0 < self.replay_rate <= 20.0,
              '(0, 20]')
        check('prune_level', isinstance(self.prune_level, int) and self.prune_level >= -1,
              '-1 (automatic), 0 (no pruning) or a level >= 1')
        check('keep_fraction', finite['keep_fraction'] and 0.0 < self.keep_fraction <= 1.0,
              '(0, 1]')
        check('budget_fraction', finite['budget_fraction'] and
              0.0 <= self.budget_fraction <= 1.0, '[0, 1] (0: no budget)')
        check('level_run', isinstance(self.level_run, bool), 'true or false')
        check('level_params', isinstance(self.level_params, str),
              "a parameter file path ('': the installed config/demo_pruned.yaml)")
        check('repeat_speed_m_s', finite['repeat_speed_m_s']
              and 0.0 < self.repeat_speed_m_s <= 2.0, '(0, 2] m/s')
        check('goal_tolerance_m', finite['goal_tolerance_m'] and self.goal_tolerance_m > 0.0,
              '> 0 m')
        check('time_factor', finite['time_factor'] and 1.0 <= self.time_factor <= 100.0,
              '[1, 100]')
        check('turn_allowance_s', finite['turn_allowance_s'] and self.turn_allowance_s >= 0.0,
              '>= 0 s')
        check('startup_timeout_s', finite['startup_timeout_s'] and self.startup_timeout_s > 0,
              '> 0 s')
        check('stop_timeout_s', finite['stop_timeout_s'] and self.stop_timeout_s > 0, '> 0 s')
        check('domain_id', isinstance(self.domain_id, int) and 0 <= self.domain_id <= 232,
              '[0, 232]')
        check('progress_period_s', finite['progress_period_s'] and self.progress_period_s > 0,
              '> 0 s')

    @classmethod
    def quick(cls, **overrides: Any) -> DemoConfig:
        """Return the settings of ``ltmap demo --quick``: an 8 m route, tighter deadlines.

        :param overrides: fields to set differently.
        :returns: the config.
        """
        values: dict[str, Any] = {'length_m': 8.0, 'time_factor': 2.5,
                                  'turn_allowance_s': 20.0}
        values.update(overrides)
        return cls(**values)

    def leg_timeout_s(self) -> float:
        """Return the deadline of one repeat leg [s]."""
        return self.time_factor * self.length_m / self.repeat_speed_m_s + self.turn_allowance_s
