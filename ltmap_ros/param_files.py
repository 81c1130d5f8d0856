"""Write the node parameter files of config/ from the parameter tables (their only source).

``python -m ltmap_ros.param_files [CONFIG_DIR]`` rewrites ``teach.yaml``, ``repeat.yaml``,
``simulate.yaml`` and ``replay.yaml`` with every parameter, its comment (what it does, unit,
range, when a running node takes a change) and its default; ``test_teach.py`` checks that the
files in ``config/`` are exactly what this writes, so edit the tables
(:class:`ltmap_ros.teach.TeachParameters`, :class:`ltmap_ros.repeat.RepeatParameters`,
:class:`ltmap_ros.node_params.SimulateParameters`,
:class:`ltmap_ros.node_params.ReplayParameters`), then run this.

Also the lookups of the package's configuration files: :func:`default_params_file` and
:func:`default_camera_yaml` find a file of ``config/`` (in the source tree, else in the installed
share folder), and :func:`parse_overrides` reads the ``-p NAME:=VALUE`` options of ``ltmap``.
"""

from __future__ import annotations

import os
from pathlib import Path
import sys
from typing import Any

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.params import render_parameter_file

CONFIG_DIR = Path(__file__).resolve().parents[1] / 'config'
DEFAULT_CAMERA = 'camera_catadioptric.yaml'

TEACH_HEADER = """Parameters of the teach node (ros2 run ltmap_ros teach --ros-args \
--params-file ...)
and of `ltmap teach BAG --params config/teach.yaml`: both read this file, so a bag taught
offline and the same bag replayed into the node give the same map. Every parameter, with what
it does, its unit and its allowed range; the table is ltmap_ros.teach.TeachParameters (the
single source of truth). Angles are in degrees here (*_deg) and radians inside the code."""

REPEAT_HEADER = """Parameters of the repeat node (ros2 run ltmap_ros repeat --ros-args \
--params-file ...)
and of `ltmap repeat-sim --params config/repeat.yaml`. Every parameter, with what it does, its
unit and its allowed range; the table is ltmap_ros.repeat.RepeatParameters (the single source
of truth). Angles are in degrees here (*_deg) and radians inside the code."""


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """Return ``{name: value}`` from ``NAME:=VALUE`` (or ``NAME=VALUE``) strings, YAML values.

    :raises ConfigError: for an item without ``:=`` or ``=``.
    """
    import yaml

    values: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition(':=')
        if not sep:
            name, sep, text = item.partition('=')
        if not sep or not name:
            raise ConfigError(f'parameter override {item!r} is not NAME:=VALUE')
        values[name.strip()] = yaml.safe_load(text)
    return values


def default_params_file(name: str) -> Path:
    """Return the package's ``config/<name>`` (source tree, else the installed share dir)."""
    here = CONFIG_DIR / name
    if here.is_file():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory('ltmap_ros')) / 'config' / name
    except Exception:  # noqa: BLE001 - not installed: report the source path
        return here


def default_camera_yaml() -> Path:
    """Return the package's default camera YAML (source tree, else the installed share dir).

    :raises ConfigError: if neither exists.
    """
    here = CONFIG_DIR / DEFAULT_CAMERA
    if here.is_file():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        shared = Path(get_package_share_directory('ltmap_ros')) / 'config' / DEFAULT_CAMERA
    except Exception as error:  # noqa: BLE001 - ament raises its own lookup errors
        raise ConfigError(f'no camera given and the default camera {here} is missing and '
                          f'ltmap_ros is not installed ({error})') from error
    if not shared.is_file():
        raise ConfigError(f'no camera given and the default camera is neither at {here} nor '
                          f'at {shared}')
    return shared


SIMULATE_HEADER = """Parameters of the `simulate` node (ros2 run ltmap_ros simulate --ros-args \
--params-file
install/ltmap_ros/share/ltmap_ros/config/simulate.yaml).
The synthetic world in closed loop: subscribes /cmd_vel (geometry_msgs/TwistStamped, or Twist
with stamped_cmd_vel: false) and publishes at the camera rate /camera/image_raw
(sensor_msgs/Image mono8), /odom (nav_msgs/Odometry, ground truth), /imu (sensor_msgs/Imu:
orientation, angular velocity, gravity), optionally /clock, and ~/state (std_msgs/String JSON,
transient-local: frame, time_s, x, y, z, yaw, stale, command_age_s, commands, bad_commands).
Section '/**' applies to the node whatever it is named. Floats are written with a decimal
point (5.0, not 5): a parameter's type is fixed when it is declared. The table is
ltmap_ros.node_params.SimulateParameters (the single source of truth). Angles in degrees here."""

REPLAY_HEADER = """Parameters of the `replay` node (ros2 run ltmap_ros replay --ros-args \
--params-file
install/ltmap_ros/share/ltmap_ros/config/replay.yaml -p bag:=PATH).
Plays a recorded rosbag2 bag (MCAP via the mcap library, .db3 via rosbags) onto its topics,
publishing the recorded CDR bytes unchanged. Topics whose message type is not installed are
skipped with a warning. Services: ~/pause, ~/resume (std_srvs/Trigger). Publishes ~/state
(std_msgs/String JSON, transient-local): state (waiting|playing|paused|finished|stopped),
published, per-topic counts, skipped topics, loops, position_s, duration_s, rate, errors.
Section '/**' applies to the node whatever it is named. Floats are written with a decimal
point (5.0, not 5): a parameter's type is fixed when it is declared. The table is
ltmap_ros.node_params.ReplayParameters (the single source of truth)."""


def config_tables() -> list[tuple[str, type, str, str]]:
    """Return ``(file name, table, section, header)`` of every node parameter file."""
    from ltmap_ros.node_params import ReplayParameters, SimulateParameters
    from ltmap_ros.repeat import REPEAT_NODE_NAME, RepeatParameters
    from ltmap_ros.teach import TEACH_NODE_NAME, TeachParameters

    return [('teach.yaml', TeachParameters, TEACH_NODE_NAME, TEACH_HEADER),
            ('repeat.yaml', RepeatParameters, REPEAT_NODE_NAME, REPEAT_HEADER),
            ('simulate.yaml', SimulateParameters, '/**', SIMULATE_HEADER),
            ('replay.yaml', ReplayParameters, '/**', REPLAY_HEADER)]


def write_config_files(folder: str | Path) -> list[Path]:
    """Write every node parameter file into ``folder`` atomically; return the paths."""
    folder = Path(folder)
    written = []
    for name, cls, node, header in config_tables():
        path = folder / name
        temporary = path.with_suffix('.yaml.tmp')
        temporary.write_text(render_parameter_file(cls, node, header), encoding='utf-8')
        os.replace(temporary, path)
        written.append(path)
    return written


if __name__ == '__main__':
    target = sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / 'config'
    for written_path in write_config_files(target):
        print(f'wrote {written_path}')
