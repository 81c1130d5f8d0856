"""A node's parameter table declared on the node, bound to the frozen table instance.

The table is a node parameter dataclass of :mod:`ltmap_ros.params` (``TeachParameters``,
``RepeatParameters``, ``SimulateParameters``, ``ReplayParameters``): each row becomes a
declared parameter whose ``ParameterDescriptor`` carries the description (with the unit), the
range (``FloatingPointRange`` / ``IntegerRange``, enforced by rclpy), the choices, and
``read_only`` where the row's run-time rule is ``'never'``. Stricter rules (choices, finite
values, cross-field checks) are enforced by building the dataclass.
"""

from __future__ import annotations

import array
import math
from typing import Any, Callable, Generic, Iterable, Sequence, TypeVar

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ltmap_ros.core.errors import ConfigError
from ltmap_ros.params import from_mapping, parameter_specs, ParameterSpec
from ltmap_ros.ros.checks import warn_unknown_parameters

C = TypeVar('C')

_TYPES = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER,
          float: Parameter.Type.DOUBLE, str: Parameter.Type.STRING,
          tuple: Parameter.Type.STRING_ARRAY}
_INT64_MAX = 2 ** 63 - 1


def parameter_type(spec: ParameterSpec) -> Parameter.Type:
    """Return the rclpy parameter type of a table row.

    :param spec: the row.
    :returns: the :class:`Parameter.Type` of its kind.
    """
    return _TYPES[spec.kind]


def descriptor(spec: ParameterSpec, read_only: bool | None = None) -> ParameterDescriptor:
    """Return the :class:`ParameterDescriptor` of a table row.

    :param spec: the row.
    :param read_only: override of ``spec.read_only`` (used while declaring an empty array).
    :returns: descriptor with description (and unit), constraints text and numeric range.
    """
    kind = parameter_type(spec)
    result = ParameterDescriptor(
        name=spec.name, type=kind.value, description=spec.full_description(),
        read_only=spec.read_only if read_only is None else read_only)
    constraints = []
    if spec.choices:
        constraints.append('one of: ' + ', '.join(spec.choices))
    if spec.minimum is not None or spec.maximum is not None:
        if kind == Parameter.Type.DOUBLE:
            low = -math.inf if spec.minimum is None else float(spec.minimum)
            high = math.inf if spec.maximum is None else float(spec.maximum)
            result.floating_point_range = [
                FloatingPointRange(from_value=low, to_value=high, step=0.0)]
        elif kind == Parameter.Type.INTEGER:
            low = -_INT64_MAX if spec.minimum is None else int(spec.minimum)
            high = _INT64_MAX if spec.maximum is None else int(spec.maximum)
            result.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
        constraints.append(f'range: [{spec.minimum}, {spec.maximum}]')
    result.additional_constraints = '; '.join(constraints)
    return result


def python_value(value: Any) -> Any:
    """Return a parameter value as plain Python: arrays become tuples, the rest unchanged.

    :param value: a value as rclpy stores it (lists and ``array.array`` for arrays).
    :returns: bool/int/float/str, or a tuple of them.
    """
    if isinstance(value, (list, tuple, array.array)):
        return tuple(value)
    return value


def declare_parameters(node: Node, specs: Sequence[ParameterSpec]) -> dict[str, Any]:
    """Declare every row of ``specs`` on ``node`` and return their effective values.

    Overrides (``--params-file``, ``-p``, ``parameter_overrides``) win over the defaults. An
    empty array default is declared by type (rclpy would infer a byte array from ``[]``) and
    then initialised, so ``ros2 param get`` shows it; a YAML ``[]`` also means the default.

    :param node: the node to declare on.
    :param specs: the rows.
    :returns: ``{name: value}`` with arrays as tuples.
    :raises ConfigError: if an override has the wrong type or lies outside its range.
    """
    values: dict[str, Any] = {}
    for spec in specs:
        kind = parameter_type(spec)
        try:
            if spec.kind is tuple and len(spec.default) == 0:
                parameter = node.declare_parameter(spec.name, kind, descriptor(spec, False))
                if parameter.type_ == Parameter.Type.NOT_SET:
                    node.set_parameters([Parameter(spec.name, kind, [])])
                if spec.read_only:
                    node.set_descriptor(spec.name, descriptor(spec))
                parameter = node.get_parameter(spec.name)
            else:
                default = list(spec.default) if spec.kind is tuple else spec.default
                parameter = node.declare_parameter(spec.name, default, descriptor(spec))
        except (InvalidParameterTypeException, InvalidParameterValueException) as error:
            raise ConfigError(f'parameter {spec.name!r}: {error}') from error
        values[spec.name] = python_value(parameter.value)
    return values


class NodeParameters(Generic[C]):
    """A node's parameter table, declared on the node and bound to a frozen instance of it.

    On a set request, the on-set callback only validates: it builds the candidate instance and
    refuses with the :class:`ConfigError` text as the reason (the old value is kept); rclpy
    itself refuses read-only rows (rule ``'never'``) and values out of their range. After a
    successful set, the post-set callback rebuilds :attr:`config` and calls ``on_change``.

    :param node: the node.
    :param table: the node parameter dataclass (every parameter of the node, in one place).
    :param on_change: ``on_change(old, new, changed_names)`` after a successful set.
    :raises ConfigError: if the initial values do not make a valid instance.

    Parameters given to the node (parameter file, ``-p``) that the table does not declare are
    warned about one by one and listed in :attr:`unknown`.
    """

    def __init__(self, node: Node, table: type[C],
                 on_change: Callable[[C, C, frozenset[str]], None] | None = None) -> None:
        self._node = node
        self._table = table
        self.specs = {spec.name: spec for spec in parameter_specs(table)}
        self._on_change = on_change
        self.values = declare_parameters(node, tuple(self.specs.values()))
        # a typo in a parameter file: warned about, one line per name (the value is ignored)
        self.unknown = sorted(warn_unknown_parameters(node, self.specs))
        self.config: C = self._build(self.values)
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def runtime(self, names: Iterable[str]) -> frozenset[str]:
        """Return the run-time rules of the parameters ``names``.

        :param names: parameter names of the table.
        :returns: the set of their rules (``'live'``, ``'restart'``, ``'never'``).
        """
        return frozenset(self.specs[name].runtime for name in names)

    def _build(self, values: dict[str, Any]) -> C:
        return from_mapping(self._table, values)

    def _candidate(self, parameters: Iterable[Parameter]) -> dict[str, Any]:
        candidate = dict(self.values)
        for parameter in parameters:
            if parameter.name in self.specs:
                candidate[parameter.name] = python_value(parameter.value)
        return candidate

    def _validate(self, parameters: list[Parameter]) -> SetParametersResult:
        try:
            self._build(self._candidate(parameters))
        except (ConfigError, ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True, reason='')

    def _apply(self, parameters: list[Parameter]) -> None:
        changed = frozenset(p.name for p in parameters if p.name in self.specs)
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
