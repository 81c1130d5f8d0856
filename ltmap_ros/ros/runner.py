"""The node runner: the Jazzy ``main()`` pattern.

Optionally with signal handlers that let a node publish while it is destroyed.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from typing import Any, Callable, Sequence

import rclpy
from rclpy.exceptions import (InvalidNamespaceException, InvalidNodeNameException,
                              InvalidServiceNameException, InvalidTopicNameException)
from rclpy.executors import ExternalShutdownException
import rclpy.logging
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from ltmap_ros.core.errors import LtmapError
from ltmap_ros.ros.checks import one_line

# rclpy's refusals of a name given on the command line or in a parameter: one line, no traceback
_INPUT_ERRORS = (InvalidNamespaceException, InvalidNodeNameException, InvalidServiceNameException,
                 InvalidTopicNameException)


class ShutdownSignals:
    """SIGINT and SIGTERM handlers that end ``rclpy.spin`` but leave the context valid.

    They stand in for rclpy's own handlers (``rclpy.init(signal_handler_options=NO)``), which
    shut the context down before the node is destroyed, so that ``destroy_node`` can still
    publish. The first signal raises ``KeyboardInterrupt`` in the main thread: at once while
    the node is being built, else from a guard condition of the node, i.e. between two of its
    callbacks (a wakeup fd read by a thread triggers the guard condition, so an executor
    blocked in its wait wakes up). A first signal after the spin has ended does nothing (the
    final work is under way); a second signal raises ``KeyboardInterrupt`` wherever the main
    thread is, cutting the final work short.

    :meth:`install` and :meth:`uninstall` must be called from the main thread.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.received: list[int] = []   # the signals handled so far
        self._guard: Any = None
        self._old_handlers: dict[int, Any] = {}
        self._old_wakeup_fd = -1
        self._read_fd = self._write_fd = -1
        self._thread: threading.Thread | None = None

    def install(self) -> None:
        """Install the handlers and the wakeup fd (the previous ones are kept to restore)."""
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._write_fd, False)   # the C-level handler must never block
        self._thread = threading.Thread(target=self._wake, name='ltmap-signals', daemon=True)
        self._thread.start()
        self._old_wakeup_fd = signal.set_wakeup_fd(self._write_fd, warn_on_full_buffer=False)
        for signum in self.SIGNALS:
            self._old_handlers[signum] = signal.signal(signum, self._on_signal)

    def watch(self, node: Node) -> None:
        """Make the next signal end the spin of ``node`` (call before spinning it).

        :param node: the node; the guard condition created on it dies with it.
        """
        self._guard = node.create_guard_condition(self._end_spin)

    def uninstall(self) -> None:
        """Restore the previous handlers and wakeup fd; stop the thread."""
        for signum, handler in self._old_handlers.items():
            signal.signal(signum, handler)
        self._old_handlers.clear()
        if self._write_fd >= 0:
            signal.set_wakeup_fd(self._old_wakeup_fd)
            os.close(self._write_fd)    # the thread reads end-of-file and returns
            self._write_fd = -1
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._read_fd >= 0:
            os.close(self._read_fd)
            self._read_fd = -1
        self._guard = None

    def _on_signal(self, signum: int, frame: Any) -> None:
        first = not self.received
        self.received.append(signum)
        if not first or self._guard is None:
            raise KeyboardInterrupt
        self._trigger()     # the wakeup thread does too; a second trigger is harmless

    def _wake(self) -> None:
        """Trigger the guard condition for every SIGINT/SIGTERM (runs in its own thread)."""
        while True:
            try:
                data = os.read(self._read_fd, 64)
            except OSError:
                return
            if not data:
                return
            if any(signum in data for signum in self.SIGNALS):
                self._trigger()

    def _trigger(self) -> None:
        guard = self._guard
        if guard is None:
            return
        try:
            guard.trigger()
        except Exception:  # noqa: BLE001 - destroyed with its node: the spin is over anyway
            pass

    def _end_spin(self) -> None:
        raise KeyboardInterrupt


def params_file_problem(args: Sequence[str]) -> str | None:
    """Return why a ``--params-file`` of the command line cannot be read, or None.

    rcl would refuse it too, with a traceback and a line of its own; this names the file.

    :param args: the command line.
    :returns: ``'--params-file PATH: reason'``, or None if every one is a readable file.
    """
    for flag, value in zip(args, args[1:]):
        if flag != '--params-file':
            continue
        if not os.path.isfile(value):
            what = 'is not a file' if os.path.exists(value) else 'does not exist'
            return f'--params-file {value}: {what}'
        try:
            with open(value, 'rb') as stream:
                stream.read(1)
        except OSError as error:
            return f'--params-file {value}: cannot be read ({error.strerror or error})'
    return None


def run_node(make_node: Callable[[], Node], args: Sequence[str] | None = None, *,
             publish_on_shutdown: bool = False) -> int:
    """Run a node the Jazzy way and return the process exit code.

    By default ``rclpy.init`` installs rclpy's SIGINT and SIGTERM handlers, which shut the
    context down; the spin then ends with :class:`ExternalShutdownException` (or
    ``KeyboardInterrupt``) and the node is destroyed (its ``destroy_node`` does any final work
    that needs no ROS, e.g. saving a map). With ``publish_on_shutdown`` rclpy installs no
    handlers; :class:`ShutdownSignals` ends the spin with ``KeyboardInterrupt`` instead, and
    ``destroy_node`` runs while the context is still valid, so it can publish a last message
    and wait for its delivery. Either way a signal gives exit code 0.

    :param make_node: builds the node (after ``rclpy.init``).
    :param args: command line (default: ``sys.argv``), including ``--ros-args ...``.
    :param publish_on_shutdown: keep the context valid until the node is destroyed.
    :returns: 0 on a clean shutdown, 1 if the node could not be built from its parameters
        (one line ``cannot start: <input>: <reason>``, no traceback).
    """
    signals = ShutdownSignals() if publish_on_shutdown else None
    command_line = list(sys.argv if args is None else args)
    problem = params_file_problem(command_line)
    if problem is not None:
        print(f'cannot start: {problem}', file=sys.stderr)
        return 1
    try:
        rclpy.init(args=command_line,
                   signal_handler_options=None if signals is None else SignalHandlerOptions.NO)
    except Exception as error:  # noqa: BLE001 - rcl refuses the command line: say so, once
        print(f'cannot start: the command line {" ".join(command_line[1:])!r}: '
              f'{one_line(str(error))}', file=sys.stderr)
        return 1
    node: Node | None = None
    code = 0
    try:
        if signals is not None:
            signals.install()
        node = make_node()
        if signals is not None:
            signals.watch(node)
        # A signal during the node's construction has shut the context down already: an
        # executor made now fails half-built and prints a traceback when collected.
        if rclpy.ok():
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (LtmapError, *_INPUT_ERRORS) as error:
        if rclpy.ok():
            rclpy.logging.get_logger('ltmap_ros').fatal(f'cannot start: {one_line(str(error))}')
            code = 1
    except Exception:
        if rclpy.ok():  # a real failure, not a signal that arrived while the node was built
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        if signals is not None:
            signals.uninstall()
    return code
