"""Code style: flake8, with ament_flake8's plugins and settings (setup.cfg), finds nothing."""

from __future__ import annotations

from pathlib import Path
import re
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[1]
CHECKED = ('ltmap_ros', 'test', 'setup.py')
# The checkers ament_flake8 runs (pycodestyle, pyflakes and the plugins in requirements.txt),
# as ``flake8 --version`` names them: without one, its findings would pass unseen.
CHECKERS = ('pycodestyle', 'pyflakes', 'flake8-builtins', 'flake8-comprehensions',
            'flake8-docstrings', 'flake8-quotes', 'flake8_import_order')
FINDING = re.compile(r'^(?P<path>[^:\s]+\.py):(?P<line>\d+):(?P<column>\d+): (?P<code>[A-Z]+\d+) ')
TIMEOUT_S = 300.0


def flake8(*arguments: str) -> subprocess.CompletedProcess[str]:
    """Run this interpreter's flake8 in the repository.

    :param arguments: the command-line arguments after ``flake8``.
    :returns: the finished process, its output captured as text.
    """
    return subprocess.run([sys.executable, '-m', 'flake8', *arguments], cwd=REPO,
                          capture_output=True, text=True, timeout=TIMEOUT_S, check=False)


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8_runs_every_checker_ament_flake8_uses() -> None:
    version = flake8('--version')
    assert version.returncode == 0, version.stderr
    missing = [name for name in CHECKERS if name not in version.stdout]
    assert not missing, f'flake8 lacks {missing} (pip install -r requirements.txt):\n' \
        f'{version.stdout}'


@pytest.mark.flake8
@pytest.mark.linter
def test_code_style() -> None:
    result = flake8('--config', 'setup.cfg', *CHECKED)
    # 0: clean, 1: findings; anything else is flake8 itself failing (a config or plugin error).
    assert result.returncode in (0, 1), f'flake8 failed ({result.returncode}):\n{result.stderr}'
    findings = [line for line in result.stdout.splitlines() if FINDING.match(line)]
    if findings:
        print(result.stdout)  # with the source lines and the statistics of setup.cfg's config
    assert not findings, f'{len(findings)} code style findings:\n' + '\n'.join(findings)
    assert result.returncode == 0, result.stdout + result.stderr
