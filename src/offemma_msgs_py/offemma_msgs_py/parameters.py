"""ParameterDescriptor of a declared node parameter, one builder for both nodes, so that
`ros2 param describe` shows the same kinds of type, range and read-only note everywhere."""

from __future__ import annotations

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)

_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


def parameter_descriptor(name: str, default: bool | int | float | str, description: str,
                         value_range: tuple[float, float] | None = None, *,
                         read_only: bool = False, constraints: str = '') -> ParameterDescriptor:
    """The descriptor of a parameter typed by its default; an int default gets an integer
    range, a float one a floating-point range (step 0: any value inside)."""
    descriptor = ParameterDescriptor(name=name, type=_TYPES[type(default)],
                                     description=description, read_only=read_only,
                                     additional_constraints=constraints)
    if value_range is not None:
        low, high = value_range
        if isinstance(default, int) and not isinstance(default, bool):
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                                     step=0)]
        else:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(low), to_value=float(high), step=0.0)]
    return descriptor
