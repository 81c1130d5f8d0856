"""Issue 12: teach SIGKILLed at random moments while it saves: always the old or the new map.

50 installed ``teach`` processes, each teaching a different number of images, saving on
``~/save_map`` back to back and killed at a random moment (``faults_ros_support``; the long
form: ``python test/faults_ros_support.py kill --kills 200``). After every kill the map
loads and holds the viewframes of the map before or of the killed process. Before issue 12
this held already (the save is atomic); the test keeps it so.
"""

from __future__ import annotations

from pathlib import Path

from faults_ros_support import kill_teach_while_saving, make_bag
import pytest

from ros_support import executable  # noqa: F401 - the ROS tier (installed executables)


@pytest.mark.slow
def test_sigkill_while_saving_leaves_the_old_or_the_new_map(tmp_path: Path) -> None:
    bag = make_bag(tmp_path, length_m=3.0)
    result = kill_teach_while_saving(tmp_path, bag, kills=50, seed=12)
    assert result.kills == 50 and not result.failures, result.failures
    # attempts whose images never reached teach (DDS under load) are retried, not kills
    assert len(result.undelivered) <= 10, result.undelivered
    assert len(set(result.viewframes_seen)) > 1        # the maps differed: old vs new is seen
    assert sum(result.saves_before_kill) > 50          # killed among saves, not before them
