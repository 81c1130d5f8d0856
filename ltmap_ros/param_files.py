"""Write config/teach.yaml and config/repeat.yaml from the parameter tables (their only source).

``python -m ltmap_ros.param_files [CONFIG_DIR]`` rewrites both files with every parameter, its
comment (what it does, unit, range) and its default; ``test_teach.py`` checks that the files in
``config/`` hold exactly the tables' parameters and defaults, so edit the tables
(:class:`ltmap_ros.teach.TeachParameters`, :class:`ltmap_ros.repeat.RepeatParameters`), then
run this.
"""

from __future__ import annotations

import os
from pathlib import Path
import sys

from ltmap_ros.params import render_parameter_file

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


def write_config_files(folder: str | Path) -> list[Path]:
    """Write ``teach.yaml`` and ``repeat.yaml`` into ``folder`` atomically; return the paths."""
    from ltmap_ros.repeat import REPEAT_NODE_NAME, RepeatParameters
    from ltmap_ros.teach import TEACH_NODE_NAME, TeachParameters

    folder = Path(folder)
    written = []
    for name, cls, node, header in (('teach.yaml', TeachParameters, TEACH_NODE_NAME,
                                     TEACH_HEADER),
                                    ('repeat.yaml', RepeatParameters, REPEAT_NODE_NAME,
                                     REPEAT_HEADER)):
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
