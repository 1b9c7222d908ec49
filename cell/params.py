"""ROS parameters from a frozen core config dataclass: one parameter per field.

Defaults and validation live once, in the core `*Config` dataclass; the node declares one
parameter per field (typed from the default), reads them back and builds the config. A bad
value stops start-up with a message naming the parameter (the dataclass's own error).
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor

T = TypeVar('T')


class ParameterError(ValueError):
    """A node parameter has a bad value (the message names it)."""


def _ros_default(value: Any) -> Any:
    """Map a dataclass default to a ROS-declarable value (tuples -> lists, None -> '')."""
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, dict):
        return ''  # dict fields travel as YAML text
    return value


def declare_config(node: Any, cls: type[T], *, prefix: str = '',
                   overrides: dict[str, Any] | None = None) -> T:
    """Declare one parameter per field of `cls`, then build and validate the config.

    Args:
        node: the rclpy Node.
        cls: a frozen dataclass whose fields have defaults.
        prefix: parameter name prefix (e.g. 'camera.').
        overrides: values replacing the dataclass defaults before declaration (e.g. from a
            scenario); ROS parameters (params file, command line) still win.

    Raises:
        ParameterError: a value fails the dataclass's validation (named in the message).
    """
    import yaml

    overrides = overrides or {}
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            default = f.default_factory()  # type: ignore[misc]
        else:
            raise ParameterError(f'{cls.__name__}.{f.name} has no default')
        default = overrides.get(f.name, default)
        name = prefix + f.name
        is_dict = isinstance(default, dict)
        ros_default = yaml.safe_dump(default) if is_dict else _ros_default(default)
        desc = ParameterDescriptor(description=f'{cls.__name__}.{f.name}')
        if isinstance(ros_default, list) and not ros_default:
            # An empty default carries no element type: our array fields are float arrays.
            from rclpy.parameter import Parameter
            value = node.declare_parameter(name, Parameter.Type.DOUBLE_ARRAY, desc).value or []
        else:
            value = node.declare_parameter(name, ros_default, desc).value
        if is_dict:
            value = yaml.safe_load(value) if value else {}
        elif isinstance(default, tuple):
            value = tuple(value)
        kwargs[f.name] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f'{node.get_name()}: bad parameter: {exc}') from exc
