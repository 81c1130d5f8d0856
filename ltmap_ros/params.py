"""Node parameters declared once: a frozen dataclass per node whose fields ARE the parameter names.

All four nodes (teach, repeat, simulate, replay) declare their parameters this way; the teach
and repeat nodes, ``ltmap teach`` and ``ltmap repeat-sim`` also read the same ROS 2 parameter
files (``config/teach.yaml``, ``config/repeat.yaml``)::

    teach:                       # the node name, '/teach', or '/**' (every node)
      ros__parameters:
        image_topic: /camera/image_raw
        tree_max_angle_deg: 2.0

A node parameter dataclass declares each field with :func:`parameter`, which stores its
description, unit, range or choices and run-time rule (:data:`RUNTIME_RULES`) in the field's
metadata. :func:`parameter_specs` turns that into a table of :class:`ParameterSpec` that a ROS
node iterates to declare ``ParameterDescriptor`` objects (:mod:`ltmap_ros.ros.parameters`:
ranges as ``FloatingPointRange`` / ``IntegerRange``, ``read_only`` where the rule is
``'never'``), :func:`validate_fields` checks an instance against it (call it from
``__post_init__``), :func:`from_mapping` builds an instance from a flat ``{name: value}`` mapping
(the ROS parameters, or a parameter file's section) and :func:`render_parameter_file` writes
the commented YAML file from the same table, so the table is the single source of truth.
Nested YAML mappings are flattened with dots (``orb: {n_features: 500}`` -> ``orb.n_features``),
as ROS 2 does.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import math
from pathlib import Path
from typing import Any, Mapping, Sequence, TypeVar

from ltmap_ros.core.errors import ConfigError

T = TypeVar('T')

# QoS reliabilities a node parameter may name (ltmap_ros.ros.qos.reliability_policy)
RELIABILITIES = ('best_effort', 'reliable')

# When a running node may take a new value of a parameter:
#   live     applied at once, the node keeps its state (a speed limit, a pruning level);
#   restart  accepted, and the node rebuilds what uses it (the repeat node starts following
#            the route again, the teach node makes a new landmark extractor);
#   never    read-only once the node runs (topics, QoS, what the map built so far depends on).
RUNTIME_RULES = ('live', 'restart', 'never')

# a tuple default declares a string array parameter (a YAML list of strings)
_KIND_NAMES = {bool: 'bool', int: 'int', float: 'float', str: 'string', tuple: 'string array'}


@dataclass(frozen=True)
class ParameterSpec:
    """One node parameter: name, type, default, documentation and allowed values.

    :param name: the ROS parameter name (the dataclass field name).
    :param kind: ``bool``, ``int``, ``float``, ``str``, or ``tuple`` (of strings).
    :param default: the default value.
    :param description: what the parameter does (one or two sentences).
    :param unit: its unit (``'m/s'``, ``'rad/s'``, ``'s'``, ``'deg'``, ``'bits'``), or ``''``.
    :param minimum: smallest allowed value (numbers, inclusive), or ``None``.
    :param maximum: largest allowed value (numbers, inclusive), or ``None``.
    :param choices: the allowed values (strings); empty: any string.
    :param runtime: when a running node takes a new value: one of :data:`RUNTIME_RULES`.
    :raises ConfigError: for an unknown run-time rule.
    """

    name: str
    kind: type
    default: Any
    description: str
    unit: str = ''
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple[str, ...] = ()
    runtime: str = 'live'

    def __post_init__(self) -> None:
        if self.runtime not in RUNTIME_RULES:
            raise ConfigError(f'parameter {self.name!r}: run-time rule {self.runtime!r} is not '
                              f'one of {RUNTIME_RULES}')

    @property
    def read_only(self) -> bool:
        """Return True where the value cannot change once the node runs (rule ``'never'``)."""
        return self.runtime == 'never'

    @property
    def kind_name(self) -> str:
        """Return the type as a word (``'bool'``, ``'int'``, ``'float'``, ``'string'``)."""
        return _KIND_NAMES[self.kind]

    def allowed(self) -> str:
        """Return the allowed values in words, e.g. ``'[0.0, 5.0]'`` or ``'one of a|b'``."""
        if self.choices:
            return 'one of ' + '|'.join(self.choices)
        if self.minimum is None and self.maximum is None:
            return 'any'
        low = '-inf' if self.minimum is None else repr(self.kind(self.minimum))
        high = 'inf' if self.maximum is None else repr(self.kind(self.maximum))
        return f'[{low}, {high}]'

    def full_description(self) -> str:
        """Return the description with its unit, e.g. ``'Speed limit [m/s].'``."""
        if not self.unit:
            return self.description
        text = self.description.rstrip('.')
        return f'{text} [{self.unit}].'

    def check(self, value: Any) -> Any:
        """Return ``value`` converted to this parameter's type, or raise if not allowed.

        Integers are accepted for float parameters (YAML ``5`` for ``5.0``); nothing else is
        converted: a string is not a number and a number is not a bool.

        :raises ConfigError: naming the parameter, the bad value and the allowed range.
        """
        where = f'parameter {self.name!r}'
        if self.kind is tuple:
            if not isinstance(value, (list, tuple)) or \
                    not all(isinstance(item, str) for item in value):
                raise ConfigError(f'{where} must be a list of strings, got {value!r}')
            return tuple(value)
        if self.kind is bool:
            if not isinstance(value, bool):
                raise ConfigError(f'{where} must be a bool (true/false), got {value!r}')
            return value
        if self.kind is str:
            if not isinstance(value, str):
                raise ConfigError(f'{where} must be a string, got {value!r}')
            if self.choices and value not in self.choices:
                raise ConfigError(f'{where} is {value!r}; allowed: {self.allowed()}')
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f'{where} must be a number ({self.kind_name}), got {value!r}')
        if self.kind is int:
            if isinstance(value, float):
                if not value.is_integer():
                    raise ConfigError(f'{where} must be an integer, got {value!r}')
                value = int(value)
        else:
            value = float(value)
            if not math.isfinite(value):
                raise ConfigError(f'{where} must be finite, got {value!r}')
        if (self.minimum is not None and value < self.minimum) or \
                (self.maximum is not None and value > self.maximum):
            unit = f' [{self.unit}]' if self.unit else ''
            raise ConfigError(f'{where} is {value!r}{unit}; allowed: {self.allowed()}')
        return value


def parameter(default: Any, description: str, *, unit: str = '', low: float | None = None,
              high: float | None = None, choices: Sequence[str] = (),
              runtime: str = 'live') -> Any:
    """Return a dataclass field that declares a node parameter; see :class:`ParameterSpec`.

    :param default: the default value; its type is the parameter's type (use ``5.0`` for a
        float, a tuple of strings for a string array).
    :param description: what the parameter does.
    :param unit: its unit, or ``''``.
    :param low: smallest allowed value (inclusive), numbers only.
    :param high: largest allowed value (inclusive), numbers only.
    :param choices: the allowed values, strings only.
    :param runtime: when a running node takes a new value: ``'live'`` (at once),
        ``'restart'`` (the node rebuilds what uses it) or ``'never'`` (read-only).
    :returns: a ``dataclasses.field`` carrying the documentation in its metadata.
    :raises ConfigError: for an unknown run-time rule.
    """
    if runtime not in RUNTIME_RULES:
        raise ConfigError(f'run-time rule {runtime!r} is not one of {RUNTIME_RULES}')
    metadata = {'ltmap_parameter': {
        'description': description, 'unit': unit, 'minimum': low, 'maximum': high,
        'choices': tuple(choices), 'runtime': runtime}}
    return dataclasses.field(default=default, metadata=metadata)


def with_runtime(base: type, name: str, runtime: str) -> Any:
    """Return the field ``name`` of the parameter dataclass ``base`` with another run-time rule.

    For a subclass table that shares a parameter but not its rule, e.g. in the teach node the
    visual compass's settings are ``'never'`` (its yaw is built with them), while the repeat
    node rebuilds its compass (``'restart'``)::

        compass_seed: int = with_runtime(CameraInputParameters, 'compass_seed', 'never')

    :param base: the dataclass that declares the parameter.
    :param name: the field name.
    :param runtime: the rule in the subclass, one of :data:`RUNTIME_RULES`.
    :returns: a ``dataclasses.field`` with the same default and documentation.
    :raises ConfigError: if ``base`` has no such parameter or the rule is unknown.
    """
    found = {item.name: item for item in dataclasses.fields(base)}.get(name)
    meta = None if found is None else found.metadata.get('ltmap_parameter')
    if found is None or meta is None:
        raise ConfigError(f'{base.__name__} declares no parameter {name!r}')
    return parameter(found.default, meta['description'], unit=meta['unit'], low=meta['minimum'],
                     high=meta['maximum'], choices=meta['choices'], runtime=runtime)


def parameter_specs(cls: type) -> tuple[ParameterSpec, ...]:
    """Return the parameter table of a node parameter dataclass, in declaration order.

    :param cls: a dataclass whose fields were declared with :func:`parameter`.
    :raises ConfigError: if a field is not a declared parameter or has an unsupported type.
    """
    specs = []
    for item in dataclasses.fields(cls):
        meta = item.metadata.get('ltmap_parameter')
        if meta is None:
            raise ConfigError(f'{cls.__name__}.{item.name} is not declared with parameter()')
        default: Any = item.default
        kind = type(default)
        if kind not in _KIND_NAMES or \
                (kind is tuple and not all(isinstance(v, str) for v in default)):
            raise ConfigError(f'{cls.__name__}.{item.name}: unsupported type {kind.__name__}')
        specs.append(ParameterSpec(name=item.name, kind=kind, default=item.default, **meta))
    return tuple(specs)


def validate_fields(instance: Any) -> None:
    """Check (and normalise int -> float) every field of a node parameter dataclass instance.

    Call it from ``__post_init__``.

    :raises ConfigError: for the first field whose value is not allowed.
    """
    for spec in parameter_specs(type(instance)):
        value = spec.check(getattr(instance, spec.name))
        object.__setattr__(instance, spec.name, value)


def flatten(mapping: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Return a nested mapping flattened to dotted names, as ROS 2 reads parameter files."""
    flat: dict[str, Any] = {}
    for key, value in mapping.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def _read_sections(path: Path, node_name: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """Return the flattened ``/**`` parameters and the node's own ones from a file."""
    import yaml

    try:
        text = path.read_text(encoding='utf-8')
    except OSError as error:
        raise ConfigError(f'cannot read parameter file {path}: {error.strerror}') from error
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ConfigError(f'parameter file {path} is not valid YAML: {error}') from error
    if not isinstance(document, Mapping):
        raise ConfigError(f'parameter file {path} must map node names to ros__parameters')
    found = False
    sections: list[dict[str, Any]] = []
    for names in (('/**',), (node_name, '/' + node_name)):
        merged: dict[str, Any] = {}
        for section in names:
            if section not in document:
                continue
            body = document[section]
            if not isinstance(body, Mapping) or \
                    not isinstance(body.get('ros__parameters'), Mapping):
                raise ConfigError(f'parameter file {path}: section {section!r} has no '
                                  'ros__parameters mapping')
            merged.update(flatten(body['ros__parameters']))
            found = True
        sections.append(merged)
    if not found:
        raise ConfigError(f'parameter file {path} has no section for node {node_name!r} '
                          f'(expected {node_name!r}, {"/" + node_name!r} or "/**"); '
                          f'it has {sorted(map(str, document))}')
    return sections[0], sections[1]


def read_parameter_file(path: str | Path, node_name: str) -> dict[str, Any]:
    """Return the parameters a parameter file gives the node ``node_name``, flattened.

    Sections apply as ROS 2 applies them: ``/**`` first, then ``node_name`` or ``/node_name``
    (the node's own values win).

    :param path: a ROS 2 parameter YAML file.
    :param node_name: the node's name without namespace (``'teach'``).
    :raises ConfigError: if the file is missing, not YAML, or has no section for the node.
    """
    wildcard, own = _read_sections(Path(path), node_name)
    return {**wildcard, **own}


def from_mapping(cls: type[T], values: Mapping[str, Any], *, strict: bool = True) -> T:
    """Return an instance of the node parameter dataclass ``cls`` with ``values`` applied.

    :param values: flat ``{parameter name: value}``; parameters not given keep their default.
    :param strict: refuse names that are not parameters of ``cls`` (a typo in a YAML file
        must not pass silently); with False they are ignored.
    :raises ConfigError: for an unknown name (strict) or a value out of its range.
    """
    specs = {spec.name: spec for spec in parameter_specs(cls)}
    unknown = sorted(set(values) - set(specs))
    if unknown and strict:
        raise ConfigError(f'unknown parameter(s) {unknown} for {cls.__name__}; '
                          f'known: {sorted(specs)}')
    kwargs = {name: specs[name].check(value) for name, value in values.items() if name in specs}
    return cls(**kwargs)


def load_parameters(cls: type[T], path: str | Path, node_name: str,
                    overrides: Mapping[str, Any] | None = None) -> T:
    """Return ``cls`` built from a parameter file's sections for ``node_name`` plus overrides.

    Names in a ``/**`` section that ``cls`` does not know are ignored (they may be meant for
    other nodes); names in the node's own section must all be known.

    :param overrides: values that win over the file's (e.g. from the command line).
    :raises ConfigError: as :func:`read_parameter_file`, for an unknown name in the node's
        section, or a value out of its range (the message names the file).
    """
    path = Path(path)
    wildcard, own = _read_sections(path, node_name)
    known = {spec.name for spec in parameter_specs(cls)}
    unknown = sorted(set(own) - known)
    if unknown:
        raise ConfigError(f'parameter file {path}: unknown parameter(s) {unknown} for node '
                          f'{node_name!r}')
    values = {name: value for name, value in {**wildcard, **own}.items() if name in known}
    values.update(overrides or {})
    try:
        return from_mapping(cls, values)
    except ConfigError as error:
        raise ConfigError(f'parameter file {path}: {error}') from error


def _yaml_scalar(value: Any) -> str:
    if isinstance(value, tuple):
        return '[' + ', '.join(_yaml_scalar(item) for item in value) + ']'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if value == '' or value.strip() != value or value.lower() in (
            'true', 'false', 'yes', 'no', 'on', 'off', 'null', '~') or \
            any(ch in value for ch in ':#{}[],&*!|>\'"%@`') or value[0].isdigit():
        return "'" + value.replace("'", "''") + "'"
    return value


_RUNTIME_WORDS = {'live': 'live', 'restart': 'restart', 'never': 'read-only'}
_RUNTIME_NOTE = ('live: a running node applies a change at once; restart: it takes the change '
                 'and rebuilds what uses it; read-only: fixed once the node runs.')


def _render_rows(specs: Sequence[ParameterSpec], values: Mapping[str, Any],
                 width: int) -> list[str]:
    """Return the commented ``name: value`` lines of ``specs`` (``values`` win, each checked)."""
    import textwrap

    lines = []
    for spec in specs:
        value = spec.check(values.get(spec.name, spec.default))
        facts = [spec.kind_name]
        if spec.allowed() != 'any':
            facts.append(spec.allowed())
        facts.append(_RUNTIME_WORDS[spec.runtime])
        notes = f'{spec.full_description()} ({", ".join(facts)})'
        for line in textwrap.wrap(notes, width=width - 6, break_on_hyphens=False):
            lines.append(f'    # {line}')
        lines.append(f'    {spec.name}: {_yaml_scalar(value)}')
    return lines


def _header_lines(header: str, width: int) -> list[str]:
    import textwrap

    lines = [f'# {line}'.rstrip() for line in header.splitlines()]
    return lines + [f'# {line}' for line in textwrap.wrap(_RUNTIME_NOTE, width=width - 2)]


def render_parameter_file(cls: type, node_name: str, header: str = '',
                          values: Mapping[str, Any] | None = None, width: int = 99) -> str:
    """Return a commented ROS 2 parameter YAML file holding every parameter of ``cls``.

    :param header: comment lines (without ``#``) written at the top.
    :param values: values to write instead of the defaults (each is checked).
    :param width: line width the comments are wrapped to.
    """
    lines = _header_lines(header, width) + [f'{node_name}:', '  ros__parameters:']
    lines += _render_rows(parameter_specs(cls), values or {}, width)
    return '\n'.join(lines) + '\n'


def render_parameter_overlay(sections: Sequence[tuple[type, str, Mapping[str, Any]]],
                             header: str = '', width: int = 99) -> str:
    """Return a commented parameter YAML file holding only some parameters of some nodes.

    An overlay is given after a node's full parameter file (a second ``--params-file``; the
    later file wins), so it lists only what it changes, each with the comment of its table row.

    :param sections: ``(table, node name, {parameter: value})`` per node section, in order.
    :param header: comment lines (without ``#``) written at the top.
    :param width: line width the comments are wrapped to.
    :raises ConfigError: for a name the table does not have or a value out of its range.
    """
    lines = _header_lines(header, width)
    for cls, node_name, values in sections:
        specs = {spec.name: spec for spec in parameter_specs(cls)}
        unknown = sorted(set(values) - set(specs))
        if unknown:
            raise ConfigError(f'unknown parameter(s) {unknown} for {cls.__name__}')
        lines += [f'{node_name}:', '  ros__parameters:']
        lines += _render_rows([specs[name] for name in values], values, width)
    return '\n'.join(lines) + '\n'
