"""Run the installed ltmap_ros node executables as child processes, as ``ros2 run`` does.

They are stopped in order (SIGINT, then SIGTERM, then SIGKILL at deadlines). Used by ``ltmap
demo`` and by the tests that start nodes.
"""

from __future__ import annotations

import os
from pathlib import Path
import shlex
import signal
import subprocess
import time
from typing import Any, Callable, Sequence

PACKAGE = 'ltmap_ros'
POLL_S = 0.02


def wait_for(predicate: Callable[[], Any], timeout_s: float, poll_s: float = POLL_S) -> bool:
    """Poll ``predicate`` until it returns true or ``timeout_s`` [s] have passed.

    :param predicate: condition to wait for (called in the calling thread).
    :param timeout_s: deadline [s].
    :param poll_s: time between polls [s].
    :returns: True if the condition held before the deadline.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll_s)


def package_prefix() -> Path:
    """Return the install prefix of ltmap_ros from the ament index (``install/ltmap_ros``).

    :returns: the prefix.
    :raises ament_index_python.packages.PackageNotFoundError: if the package is not installed
        or ``install/setup.bash`` was not sourced.
    """
    from ament_index_python.packages import get_package_prefix
    return Path(get_package_prefix(PACKAGE))


def executable(name: str) -> Path:
    """Return the installed console script ``lib/ltmap_ros/<name>``.

    :param name: teach, repeat, simulate or replay.
    :returns: its path (as ``ros2 run ltmap_ros <name>`` would find it).
    """
    return package_prefix() / 'lib' / PACKAGE / name


def config_file(name: str) -> Path:
    """Return the installed parameter file ``share/ltmap_ros/config/<name>``.

    :param name: file name, e.g. ``replay.yaml``.
    :returns: its path.
    """
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory(PACKAGE)) / 'config' / name


def ros_args(params_file: Path | Sequence[Path] | None = None,
             parameters: dict[str, Any] | None = None,
             remaps: dict[str, str] | None = None) -> list[str]:
    """Return a ``--ros-args`` command-line tail.

    :param params_file: a ``--params-file`` to load, or several (in order: a later file's
        values win).
    :param parameters: ``-p name:=value`` overrides (values in YAML syntax: strings as they
        are, bools as ``true``/``false``, floats with a decimal point).
    :param remaps: ``-r from:=to`` remappings.
    :returns: the argument list (empty if nothing is given).
    """
    args: list[str] = []
    files = [params_file] if isinstance(params_file, (str, Path)) else list(params_file or ())
    for path in files:
        args += ['--params-file', str(path)]
    for name, value in (parameters or {}).items():
        args += ['-p', f'{name}:={yaml_value(value)}']
    for source, target in (remaps or {}).items():
        args += ['-r', f'{source}:={target}']
    return ['--ros-args', *args] if args else []


def yaml_value(value: Any) -> str:
    """Return ``value`` written as a ``-p name:=value`` override (YAML syntax).

    :param value: a str (passed as it is), bool, int, float or list of those.
    :returns: the text; a float always has a decimal point, so the parameter keeps its type.
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        text = repr(value)
        return text if any(c in text for c in '.eEn') else text + '.0'
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(yaml_value(v) if not isinstance(v, str) else f"'{v}'"
                               for v in value) + ']'
    return str(value)


class NodeProcess:
    """An installed node executable run as a child process, as ``ros2 run`` would.

    The child inherits the environment (ROS_DOMAIN_ID, RMW, discovery range); its output goes
    to ``<log_dir>/<log_name>.log`` (a file, so a chatty child never blocks on a full pipe).
    It runs in its own process group, so a Ctrl-C in the terminal reaches only the parent, which
    then stops its children in order with :meth:`stop`: SIGINT, then SIGTERM, then SIGKILL at
    their deadlines.

    :param name: the executable (teach, repeat, simulate, replay).
    :param args: arguments after the executable, e.g. from :func:`ros_args`.
    :param log_dir: folder for the log file (created if missing).
    :param env: extra environment variables.
    :param log_name: log file stem (default ``name``), e.g. ``repeat_home``.
    :param own_group: start the child in a new process group (default True).
    :param program: run this program instead of the installed executable ``name`` (tests).
    :raises FileNotFoundError: if the executable is not installed.
    """

    def __init__(self, name: str, args: Sequence[str], log_dir: Path,
                 env: dict[str, str] | None = None, log_name: str | None = None,
                 own_group: bool = True, program: Sequence[str] | None = None) -> None:
        self.name = log_name or name
        head = [str(executable(name))] if program is None else [str(p) for p in program]
        self.command = [*head, *args]
        log_dir = Path(log_dir)
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f'{self.name}.log'
        child_env = dict(os.environ)
        child_env.setdefault('PYTHONUNBUFFERED', '1')
        child_env.update(env or {})
        self._log = open(self.log_path, 'wb')
        self.started = time.monotonic()
        try:
            self.process = subprocess.Popen(
                self.command, stdout=self._log, stderr=subprocess.STDOUT, env=child_env,
                stdin=subprocess.DEVNULL, process_group=0 if own_group else None)
        except BaseException:
            self._log.close()
            raise
        self.returncode: int | None = None
        self._interrupted = False

    @property
    def pid(self) -> int:
        """Return the child's process id."""
        return self.process.pid

    def running(self) -> bool:
        """Return True while the child has not exited."""
        return self.process.poll() is None

    def output(self) -> str:
        """Return what the child has written to stdout and stderr so far."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def tail(self, lines: int = 20) -> str:
        """Return the last ``lines`` lines of the child's output.

        :param lines: how many lines.
        :returns: the text.
        """
        return '\n'.join(self.output().splitlines()[-lines:])

    def interrupt(self) -> None:
        """Send SIGINT once (a second one could cut short a node's shutdown work)."""
        if not self._interrupted and self.process.poll() is None:
            self._interrupted = True
            try:
                self.process.send_signal(signal.SIGINT)
            except ProcessLookupError:
                pass

    def stop(self, timeout_s: float = 20.0, kill_timeout_s: float = 5.0) -> int:
        """Stop the child: SIGINT, then SIGTERM and SIGKILL if it overruns its deadline.

        Idempotent: a child that has exited already only has its exit code collected, and
        SIGINT is sent only once (see :meth:`interrupt`).

        :param timeout_s: time allowed after SIGINT [s] (the node may save a map then).
        :param kill_timeout_s: time allowed after SIGTERM, and after SIGKILL [s].
        :returns: the exit code (negative: killed by that signal).
        """
        for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGTERM, kill_timeout_s),
                            (signal.SIGKILL, kill_timeout_s)):
            if self.process.poll() is not None:
                break
            if sig == signal.SIGINT:
                self.interrupt()
            else:
                try:
                    self.process.send_signal(sig)
                except ProcessLookupError:
                    break
            try:
                self.process.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                continue
        self.returncode = self.process.wait()
        if not self._log.closed:
            self._log.close()
        return self.returncode

    def __enter__(self) -> NodeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class ProcessGroup:
    """The node processes of one run; :meth:`stop_all` stops them, the newest first.

    Each command line started is appended to ``<log_dir>/commands.txt``.

    :param log_dir: folder of the children's logs.
    :param env: extra environment variables of every child.
    """

    def __init__(self, log_dir: Path, env: dict[str, str] | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.env = dict(env or {})
        self.processes: list[NodeProcess] = []
        self.exit_codes: dict[str, int] = {}

    def start(self, name: str, args: Sequence[str], log_name: str | None = None,
              program: Sequence[str] | None = None) -> NodeProcess:
        """Start an installed executable and keep it for :meth:`stop_all`.

        :param name: the executable.
        :param args: its arguments.
        :param log_name: log file stem (default ``name``).
        :param program: see :class:`NodeProcess`.
        :returns: the process.
        """
        process = NodeProcess(name, args, self.log_dir, self.env, log_name, program=program)
        with open(self.log_dir / 'commands.txt', 'a', encoding='utf-8') as commands:
            line = shlex.join(process.command).replace('\n', '\\n')
            commands.write(f'{process.name} (pid {process.pid}): {line}\n')
        self.processes.append(process)
        return process

    def stop(self, process: NodeProcess, timeout_s: float = 20.0) -> int:
        """Stop one process of the group (see :meth:`NodeProcess.stop`).

        :param process: the process.
        :param timeout_s: time allowed after SIGINT [s].
        :returns: its exit code.
        """
        code = process.stop(timeout_s)
        self.exit_codes[process.name] = code
        if process in self.processes:
            self.processes.remove(process)
        return code

    def stop_all(self, timeout_s: float = 20.0) -> dict[str, int]:
        """Stop every process still kept, the newest first.

        SIGINT goes to all of them at once (each gets ``timeout_s`` [s] to exit), then the
        stragglers get SIGTERM and SIGKILL one by one.

        :param timeout_s: time allowed after SIGINT [s].
        :returns: ``{log name: exit code}`` of every process this group stopped, earlier ones
            (:meth:`stop`) included.
        """
        live = list(reversed(self.processes))
        for process in live:
            process.interrupt()
        deadline = time.monotonic() + timeout_s
        for process in live:
            remaining = max(0.1, deadline - time.monotonic())
            self.exit_codes[process.name] = process.stop(remaining)
        self.processes.clear()
        return dict(self.exit_codes)

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()


__all__ = ['NodeProcess', 'ProcessGroup', 'config_file', 'executable', 'package_prefix',
           'ros_args', 'wait_for', 'yaml_value']
