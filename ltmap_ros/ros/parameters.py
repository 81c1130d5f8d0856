"""Declared node parameters bound to a frozen config built from them."""

from __future__ import annotations

import array
from dataclasses import dataclass
import math
from typing import Any, Callable, Generic, Iterable, Mapping, Sequence, TypeVar

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ltmap_ros.core.errors import ConfigError

C = TypeVar('C')

_ARRAY_TYPES = {
    'string': Parameter.Type.STRING_ARRAY,
    'double': Parameter.Type.DOUBLE_ARRAY,
    'integer': Parameter.Type.INTEGER_ARRAY,
    'bool': Parameter.Type.BOOL_ARRAY,
}
_INT64_MAX = 2 ** 63 - 1


@dataclass(frozen=True)
class ParamSpec:
    """One declared node parameter: name, default, what it does, and its allowed range.

    The parameter's type is the default's type (write floats as ``5.0``, in YAML too); an
    empty list default needs ``array_type``. ``minimum``/``maximum`` become the descriptor's
    ``FloatingPointRange``/``IntegerRange`` (inclusive, enforced by rclpy); stricter rules
    (exclusive bounds, choices, syntax) are enforced by the node's config dataclass.

    :param name: parameter name.
    :param default: default value (bool, int, float, str, or a list of one of these).
    :param description: one sentence, with the unit, shown by ``ros2 param describe``.
    :param read_only: True where the value cannot change once the node runs.
    :param minimum: inclusive lower bound for numbers (None: unbounded).
    :param maximum: inclusive upper bound for numbers (None: unbounded).
    :param choices: allowed values of a string parameter (documented in the descriptor).
    :param array_type: ``'string'|'double'|'integer'|'bool'`` for an empty list default.
    """

    name: str
    default: Any
    description: str
    read_only: bool = False
    minimum: float | int | None = None
    maximum: float | int | None = None
    choices: tuple[str, ...] = ()
    array_type: str | None = None

    def __post_init__(self) -> None:
        self.parameter_type()  # raises on a default whose type cannot be declared

    def parameter_type(self) -> Parameter.Type:
        """Return the rclpy parameter type of this parameter.

        :returns: the :class:`Parameter.Type` the default implies.
        :raises ConfigError: for an empty list without ``array_type`` or an unsupported type.
        """
        if isinstance(self.default, (list, tuple)) and len(self.default) == 0:
            if self.array_type not in _ARRAY_TYPES:
                raise ConfigError(
                    f'parameter {self.name!r}: an empty list default needs array_type in '
                    f'{sorted(_ARRAY_TYPES)}')
            return _ARRAY_TYPES[self.array_type]
        try:
            kind = Parameter.Type.from_parameter_value(
                list(self.default) if isinstance(self.default, tuple) else self.default)
        except TypeError as error:
            raise ConfigError(f'parameter {self.name!r}: {error}') from error
        if kind in (Parameter.Type.NOT_SET, Parameter.Type.BYTE_ARRAY):
            raise ConfigError(f'parameter {self.name!r}: unsupported default {self.default!r}')
        return kind

    def descriptor(self, read_only: bool | None = None) -> ParameterDescriptor:
        """Return the :class:`ParameterDescriptor` of this parameter.

        :param read_only: override of ``self.read_only`` (used while declaring).
        :returns: descriptor with description, constraints text and numeric range.
        """
        kind = self.parameter_type()
        descriptor = ParameterDescriptor(
            name=self.name, type=kind.value, description=self.description,
            read_only=self.read_only if read_only is None else read_only)
        constraints = []
        if self.choices:
            constraints.append('one of: ' + ', '.join(self.choices))
        if self.minimum is not None or self.maximum is not None:
            if kind == Parameter.Type.DOUBLE:
                low = -math.inf if self.minimum is None else float(self.minimum)
                high = math.inf if self.maximum is None else float(self.maximum)
                descriptor.floating_point_range = [
                    FloatingPointRange(from_value=low, to_value=high, step=0.0)]
            elif kind == Parameter.Type.INTEGER:
                low = -_INT64_MAX if self.minimum is None else int(self.minimum)
                high = _INT64_MAX if self.maximum is None else int(self.maximum)
                descriptor.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
            constraints.append(f'range: [{self.minimum}, {self.maximum}]')
        descriptor.additional_constraints = '; '.join(constraints)
        return descriptor


def python_value(value: Any) -> Any:
    """Return a parameter value as plain Python: arrays become tuples, the rest unchanged.

    :param value: a value as rclpy stores it (lists and ``array.array`` for arrays).
    :returns: bool/int/float/str, or a tuple of them.
    """
    if isinstance(value, (list, tuple, array.array)):
        return tuple(value)
    return value


def declare_parameters(node: Node, specs: Sequence[ParamSpec]) -> dict[str, Any]:
    """Declare every parameter of ``specs`` on ``node`` and return their effective values.

    Overrides (``--params-file``, ``-p``, ``parameter_overrides``) win over the defaults. An
    empty list default is declared by type (rclpy would infer a byte array from ``[]``) and
    then initialised, so ``ros2 param get`` shows it; a YAML ``[]`` also means the default.

    :param node: the node to declare on.
    :param specs: the parameters.
    :returns: ``{name: value}`` with arrays as tuples.
    :raises ConfigError: if an override has the wrong type or lies outside its range.
    """
    values: dict[str, Any] = {}
    for spec in specs:
        kind = spec.parameter_type()
        try:
            if isinstance(spec.default, (list, tuple)) and len(spec.default) == 0:
                parameter = node.declare_parameter(spec.name, kind, spec.descriptor(False))
                if parameter.type_ == Parameter.Type.NOT_SET:
                    node.set_parameters([Parameter(spec.name, kind, [])])
                if spec.read_only:
                    node.set_descriptor(spec.name, spec.descriptor())
                parameter = node.get_parameter(spec.name)
            else:
                default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
                parameter = node.declare_parameter(spec.name, default, spec.descriptor())
        except (InvalidParameterTypeException, InvalidParameterValueException) as error:
            raise ConfigError(f'parameter {spec.name!r}: {error}') from error
        values[spec.name] = python_value(parameter.value)
    return values


class NodeParameters(Generic[C]):
    """A node's declared parameters, bound to a frozen config built from them.

    On a set request, the on-set callback only validates: it builds the candidate config and
    refuses with the :class:`ConfigError` text as the reason (the old value is kept). After a
    successful set, the post-set callback rebuilds :attr:`config` and calls ``on_change``.

    :param node: the node.
    :param specs: every parameter of the node, in one place.
    :param build: makes the config from ``{name: value}``; raises ConfigError when invalid.
    :param on_change: ``on_change(old, new, changed_names)`` after a successful set.
    :raises ConfigError: if the initial values do not make a valid config.
    """

    def __init__(self, node: Node, specs: Sequence[ParamSpec],
                 build: Callable[[Mapping[str, Any]], C],
                 on_change: Callable[[C, C, frozenset[str]], None] | None = None) -> None:
        self._node = node
        self._specs = {spec.name: spec for spec in specs}
        self._build = build
        self._on_change = on_change
        self.values = declare_parameters(node, specs)
        self.config: C = build(self.values)
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def _candidate(self, parameters: Iterable[Parameter]) -> dict[str, Any]:
        candidate = dict(self.values)
        for parameter in parameters:
            if parameter.name in self._specs:
                candidate[parameter.name] = python_value(parameter.value)
        return candidate

    def _validate(self, parameters: list[Parameter]) -> SetParametersResult:
        try:
            self._build(self._candidate(parameters))
        except (ConfigError, ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True, reason='')

    def _apply(self, parameters: list[Parameter]) -> None:
        changed = frozenset(p.name for p in parameters if p.name in self._specs)
        if not changed:
            return
        old = self.config
        self.values = self._candidate(parameters)
        self.config = self._build(self.values)
        if self._on_change is not None:
            try:
                self._on_change(old, self.config, changed)
            except Exception as error:  # noqa: BLE001 - a callback must never kill the node
                self._node.get_logger().error(
                    f'applying parameters {sorted(changed)} failed: {error}')
