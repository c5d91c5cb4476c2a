"""Parameter descriptors and on-set results shared by the nodes.

The parameter tables themselves are plain data, without ROS, beside the code that validates the values
(``controller.config.PARAM_INFO``, ``wam.config.NODE_PARAM_INFO``): name -> ``(kind, description, range,
read_only)``, kind one of ``double``, ``integer``, ``bool``, ``string``, ``string_array``, or ``any`` (a number
or a list per joint, or "the robot's default": dynamic typing); range ``(lo, hi)`` or None.

Parameters are declared with dynamic typing first, exactly as before, so that a params file or ``-p`` keeps
giving ``rate_hz: 500`` (an integer) to a number parameter and the start-up validation keeps its own messages.
:func:`describe` then gives each its full descriptor, a static type where the value has it (an integer for a
double is converted), its range and ``read_only``. From then on rclpy itself refuses a read-only parameter, a
wrong type and a value out of range; the nodes' on-set callbacks check the rest with their start-up code.
"""
from __future__ import annotations

import math
from typing import Any

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType,
                                ParameterValue, SetParametersResult)

from ..errors import ConfigError
from ..wam.config import GAINS_AND_LIMITS, NODE_PARAM_INFO, driver_change

KINDS = {"double": ParameterType.PARAMETER_DOUBLE, "integer": ParameterType.PARAMETER_INTEGER,
         "bool": ParameterType.PARAMETER_BOOL, "string": ParameterType.PARAMETER_STRING,
         "string_array": ParameterType.PARAMETER_STRING_ARRAY}
RESTART = " (read-only: restart the node to change it)"


def descriptor(name: str, info: tuple, dynamic: bool = False, ranged: bool = True) -> ParameterDescriptor:
    """The descriptor of one parameter from its table entry.

    Args:
        name: the parameter.
        info: ``(kind, description, range, read_only)``.
        dynamic: dynamic typing even for a typed kind (its value has another type).
        ranged: with its range (not for a value outside it, e.g. NaN, which the node's own check refuses).

    Returns:
        The descriptor.
    """
    kind, text, rng, read_only = info
    d = ParameterDescriptor(name=name, description=text + (RESTART if read_only else ""), read_only=read_only)
    if kind in KINDS and not dynamic:
        d.type = KINDS[kind]
    else:
        d.dynamic_typing = True
    if rng is not None and ranged:
        lo, hi = rng
        if kind == "integer":
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
            d.additional_constraints = f"an integer in [{int(lo)}, {int(hi)}]"
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
            d.additional_constraints = f"in [{lo:g}, {hi:g}]" if math.isfinite(hi) else f">= {lo:g}"
    return d


def _coerced(kind: str, value: Any) -> ParameterValue | None:
    """The value in the kind's type, if it is one (500 for a double: 500.0; 1000.0 for an integer: 1000)."""
    if kind == "double" and isinstance(value, int) and not isinstance(value, bool):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
    if kind == "integer" and isinstance(value, float) and math.isfinite(value) and value == int(value):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=int(value))
    return None


def describe(node: Any, table: dict[str, tuple]) -> None:
    """Give every declared parameter of ``table`` its descriptor (after the start-up validation).

    A value whose type is not the kind's (and cannot be converted) keeps dynamic typing, and one outside the
    range (NaN: the node's own check then refuses it, with its reason) gets no range.

    Args:
        node: the node (its parameters already declared, with dynamic typing).
        table: name -> ``(kind, description, range, read_only)``.
    """
    for name, info in table.items():
        if not node.has_parameter(name):
            continue
        value = node.get_parameter(name).value
        try:
            node.set_descriptor(name, descriptor(name, info), _coerced(info[0], value))
        except Exception:  # noqa: BLE001 - rclpy's InvalidParameterValueException: another type, out of range
            try:
                node.set_descriptor(name, descriptor(name, info, dynamic=True))
            except Exception:  # noqa: BLE001
                node.set_descriptor(name, descriptor(name, info, dynamic=True, ranged=False))


def refused(reason: str) -> SetParametersResult:
    """A refused change, with its reason."""
    return SetParametersResult(successful=False, reason=reason)


class SaysWhen:
    """A node mixin: an accepted change's result says when it applies.

    rclpy (Jazzy) returns a bare ``successful=True`` whatever reason the on-set callback gave; both parameter
    services (``~/set_parameters``, ``~/set_parameters_atomically``) go through ``set_parameters_atomically``,
    which this fills in with the callback's ``accepted`` reason.
    """

    _when = ""

    def accepted(self, reason: str) -> SetParametersResult:
        """An accepted change; ``reason`` says when it applies (and becomes the set result's reason)."""
        self._when = reason
        return SetParametersResult(successful=True, reason=reason)

    def set_parameters_atomically(self, parameter_list: list) -> SetParametersResult:
        """rclpy's, with the reason of an accepted change."""
        self._when = ""
        result = super().set_parameters_atomically(parameter_list)
        if result.successful and not result.reason:
            result.reason = self._when
        return result


class DriverParams(SaysWhen):
    """The wam_driver node's live parameters (a mixin of WamDriverNode: it uses the node's ``core``, ``p`` and
    ``_configured``, the gains and limits the core was configured with)."""

    def _pending(self) -> list[str]:
        """Gains and limits set since the last configure (used from the next one)."""
        return [k for k in GAINS_AND_LIMITS if self._configured and self.p(k) != self._configured.get(k)]

    def _on_set_parameters(self, params):
        """``ros2 param set``: gains and limits while the arm is not active (used at the next configure),
        gravity_compensation and frame_id at any time (at once); refused otherwise, with the reason."""
        changes = {p.name: p.value for p in params}
        active = self.core is not None and self.core.running
        try:
            when = driver_change({k: self.p(k) for k in NODE_PARAM_INFO}, changes, active)
            if changes.get("gravity_compensation") and self.core is not None and self.core.model is None:
                raise ConfigError("gravity_compensation: no gravity model was loaded at configure (see the log)")
        except ConfigError as e:
            return refused(str(e))
        if "gravity_compensation" in changes and self.core is not None:
            self.core.cfg.gravity_compensation = bool(changes["gravity_compensation"])  # read by every tick
        self.get_logger().info(f"parameters {', '.join(changes)} set: {when}")
        return self.accepted(when)
