"""ROS parameter descriptors of the parameter table's rows (``predictor.parameters``)."""
from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from ..predictor import parameters


def descriptor(spec: parameters.Parameter) -> ParameterDescriptor:
    """Build the ROS descriptor of one row of the parameter table."""
    text = spec.description + (f" ({' | '.join(spec.choices)})" if spec.choices else "")
    d = ParameterDescriptor(description=text, read_only=spec.read_only)
    if spec.kind is float:
        # an integer (-p rate_hz:=10) is a float; the on-set check converts
        d.dynamic_typing = True
        if spec.range:
            d.floating_point_range = [FloatingPointRange(from_value=float(spec.range[0]),
                                                         to_value=float(spec.range[1]))]
    elif spec.kind is int and spec.range:
        d.integer_range = [IntegerRange(from_value=spec.range[0], to_value=spec.range[1], step=1)]
    return d
