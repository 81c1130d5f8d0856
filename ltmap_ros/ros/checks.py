"""Start-up checks of a node's inputs: topic names, output folders, unknown parameters.

Whatever can be checked before a node works is checked when it starts, so that a mistake
costs one line (``cannot start: ...``, exit code 1) rather than a traceback or, worse, a map
lost after minutes of teaching.
"""

from __future__ import annotations

import difflib
import os
from pathlib import Path
import tempfile
from typing import Any, Iterable

from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.validate_topic_name import validate_topic_name

from ltmap_ros.core.errors import ConfigError


def one_line(text: str) -> str:
    """Return ``text`` with its lines joined and its runs of white space made one space."""
    return ' '.join(str(text).split())


def checked_topic(node: Node, parameter: str, name: str) -> str:
    """Return the topic name ``name`` (of the parameter ``parameter``), or refuse it.

    :param node: the node that will use it (its namespace and remappings resolve it).
    :param parameter: the parameter that gave the name, for the message.
    :param name: the topic name.
    :returns: ``name`` unchanged.
    :raises ConfigError: naming the parameter, the name and why it is not a topic name.
    """
    try:
        validate_topic_name(name)
        node.resolve_topic_name(name)    # rcl's own check, after substitutions and remapping
    except Exception as error:  # noqa: BLE001 - InvalidTopicNameException, RCLError
        reason = one_line(str(error))
        if isinstance(error, InvalidTopicNameException):
            reason = reason.split(':', 1)[-1]
        reason = reason.split(', at /')[0].strip(' :') or 'invalid'
        raise ConfigError(f'parameter {parameter!r}: {name!r} is not a valid topic name '
                          f'({reason})') from error
    return name


def check_writable_folder(parameter: str, path: str | os.PathLike[str]) -> Path:
    """Refuse an output file whose folder does not exist or cannot be written.

    The folder is tried by creating (and removing) a small file in it, which also holds for a
    read-only file system, and for root, to whom permission bits do not apply.

    :param parameter: the parameter that gave the path, for the message.
    :param path: the output file.
    :returns: the path, with ``~`` expanded.
    :raises ConfigError: naming the parameter, the path and the reason.
    """
    target = Path(path).expanduser()
    folder = target.parent
    if target.is_dir():
        raise ConfigError(f'parameter {parameter!r}: {str(target)!r} is a folder, not a file')
    if not folder.is_dir():
        what = 'is not a folder' if folder.exists() else 'does not exist'
        raise ConfigError(f'parameter {parameter!r}: the folder {str(folder)!r} of '
                          f'{str(target)!r} {what}')
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix='.ltmap-probe-'):
            pass
    except OSError as error:
        raise ConfigError(f'parameter {parameter!r}: the folder {str(folder)!r} cannot be '
                          f'written ({error.strerror or error})') from error
    return target


def parameter_overrides(node: Node) -> dict[str, Any]:
    """Return the parameter overrides the node was started with (``--params-file``, ``-p``).

    rclpy keeps them (those of the node's own section and of ``/**``) in
    ``Node._parameter_overrides`` and offers no public accessor; the alternative,
    ``automatically_declare_parameters_from_overrides``, would declare every typo.

    :param node: the node.
    :returns: ``{name: Parameter}``.
    """
    return dict(getattr(node, '_parameter_overrides', {}) or {})


def unknown_parameters(node: Node, declared: Iterable[str]) -> dict[str, list[str]]:
    """Return the overrides the node does not declare, each with the declared names like it.

    :param node: the node, after declaring its parameters.
    :param declared: the names it declares (its table; rclpy's own, e.g. ``use_sim_time``,
        are checked with ``has_parameter``).
    :returns: ``{unknown name: [close declared names]}``, sorted.
    """
    known = sorted(set(declared))
    return {name: difflib.get_close_matches(name, known, n=2, cutoff=0.75)
            for name in sorted(parameter_overrides(node))
            if name not in known and not node.has_parameter(name)}


def warn_unknown_parameters(node: Node, declared: Iterable[str]) -> dict[str, list[str]]:
    """Log one warning per parameter given to the node that it does not declare.

    :param node: the node, after declaring its parameters.
    :param declared: the names it declares.
    :returns: what :func:`unknown_parameters` returns.
    """
    unknown = unknown_parameters(node, declared)
    for name, close in unknown.items():
        hint = f' (did you mean {" or ".join(repr(c) for c in close)}?)' if close else ''
        node.get_logger().warning(
            f'unknown parameter {name!r} ignored: {node.get_name()} does not declare it{hint}')
    return unknown


__all__ = ['check_writable_folder', 'checked_topic', 'one_line', 'parameter_overrides',
           'unknown_parameters', 'warn_unknown_parameters']
