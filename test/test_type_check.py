"""Type check: mypy (mypy.ini: strict for core/, vision/, bag/, default elsewhere) is clean."""

from __future__ import annotations

from pathlib import Path
import re
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / 'mypy.ini'
FINDING = re.compile(r'^(?P<path>[^:\s]+\.py):(?P<line>\d+): error: ')
TIMEOUT_S = 300.0


def mypy(*arguments: str, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    """Run this interpreter's mypy with the repository's configuration.

    :param arguments: the command-line arguments after ``mypy --config-file mypy.ini``.
    :param cwd: where to run it (module names come from the files' paths below it).
    :returns: the finished process, its output captured as text.
    """
    return subprocess.run([sys.executable, '-m', 'mypy', '--config-file', str(CONFIG),
                           *arguments], cwd=cwd, capture_output=True, text=True,
                          timeout=TIMEOUT_S, check=False)


@pytest.mark.linter
def test_type_check() -> None:
    result = mypy()
    # 0: clean, 1: errors; 2 is mypy itself failing (a bad configuration or a crash).
    assert result.returncode in (0, 1), f'mypy failed ({result.returncode}):\n' \
        f'{result.stdout}{result.stderr}'
    findings = [line for line in result.stdout.splitlines() if FINDING.match(line)]
    assert not findings, f'{len(findings)} type errors:\n' + '\n'.join(findings)
    # A section of mypy.ini naming a module that is gone.
    assert 'unused section' not in result.stdout + result.stderr, result.stdout + result.stderr
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.linter
def test_core_vision_and_bag_are_checked_strictly(tmp_path: Path) -> None:
    # The same untyped function: an error in core/, vision/ and bag/, accepted elsewhere.
    untyped = 'def double(value):\n    return 2 * value\n'
    for package in ('ltmap_ros', 'ltmap_ros/core', 'ltmap_ros/vision', 'ltmap_ros/bag',
                    'ltmap_ros/viz'):
        (tmp_path / package).mkdir(parents=True, exist_ok=True)
        (tmp_path / package / '__init__.py').write_text('', encoding='utf-8')
    files = []
    for package in ('core', 'vision', 'bag', 'viz'):
        (tmp_path / 'ltmap_ros' / package / 'untyped.py').write_text(untyped, encoding='utf-8')
        files.append(f'ltmap_ros/{package}/untyped.py')
    result = mypy('--cache-dir', str(tmp_path / 'cache'), *files, cwd=tmp_path)
    assert result.returncode == 1, result.stdout + result.stderr
    flagged = {FINDING.match(line)['path'] for line in result.stdout.splitlines()
               if FINDING.match(line) and '[no-untyped-def]' in line}
    strict = {f'ltmap_ros/{package}/untyped.py' for package in ('core', 'vision', 'bag')}
    assert flagged == strict, result.stdout
