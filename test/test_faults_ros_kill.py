"""Issue 12: teach SIGKILLed at random moments while it saves: always the old or the new map.

25 installed ``teach`` processes, each teaching a different number of images, saving on
``~/save_map`` back to back and killed at a random moment (``faults_ros_support``; the long
form: ``python test/faults_ros_support.py kill --kills 200``). After every kill the map
loads and holds the viewframes of the map before or of the killed process. Before issue 12
this held already (the save is atomic); the test keeps it so. An attempt costs about 3.5 s
on a quiet machine and more than three times that beside the rest of the suite (50 kills ran
past the 600 s test timeout once in CI): 25 here, the long form for more.
"""

from __future__ import annotations

from pathlib import Path

from faults_ros_support import kill_teach_while_saving, make_bag
import pytest

from ros_support import executable  # noqa: F401 - the ROS tier (installed executables)


KILLS = 25


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_sigkill_while_saving_leaves_the_old_or_the_new_map(tmp_path: Path) -> None:
    bag = make_bag(tmp_path, length_m=3.0)
    result = kill_teach_while_saving(tmp_path, bag, kills=KILLS, seed=12)
    assert result.kills == KILLS and not result.failures, result.failures
    # attempts whose images never reached teach (DDS under load) are retried, not kills
    assert len(result.undelivered) <= KILLS // 5, result.undelivered
    assert len(set(result.viewframes_seen)) > 1        # the maps differed: old vs new is seen
    assert sum(result.saves_before_kill) > KILLS  # killed among saves, not before them
