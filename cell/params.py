"""ROS parameters from a frozen core config dataclass: one parameter per field.

Defaults and validation live once, in the core `*Config` dataclass; the node declares one
parameter per field (typed from the default), reads them back and builds the config. A bad
value stops start-up with a message naming the parameter (the dataclass's own error).

Precedence at start-up, lowest first: the dataclass default, the `overrides` (a scenario's
section), then the ROS parameters (``--params-file`` files in order, ``-p``). The shipped
config/*.yaml files leave out every key a shipped scenario sets (test/test_params.py), so
loading them never undoes a scenario; ``cell run`` and launch/cell.launch.py pass the resolved
scenario after them.

At run time (``ros2 param set``, a parameter client) a change of one of these parameters is
validated by building the dataclass with it: a bad value is refused, ``SetParametersResult
(successful=False, reason=...)`` naming the field and the rule. A valid value is applied only
where the node says it is safe (``live``: the fields and a callback that takes the new
config); every other field is read at start-up only, and a change is refused saying so
(never accepted and ignored).

Renamed parameters (:data:`cell.core.params_file.RENAMED`): a value given under the old name
is taken for one release, with a deprecation warning naming the new one.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Collection, TypeVar

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult

from cell.core.params_file import RENAMED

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


def _from_ros(value: Any, default: Any) -> Any:
    """A ROS parameter value back in the dataclass field's type."""
    import yaml

    if isinstance(default, dict):
        return yaml.safe_load(value) if value else {}
    if isinstance(default, tuple):
        return tuple(value or ())
    return value


def _deprecated_overrides(node: Any, prefix: str, names: Collection[str]) -> dict[str, Any]:
    """Values the node was given under a renamed parameter's old name (with a warning)."""
    given = getattr(node, '_parameter_overrides', {})  # params files and -p, as rclpy read them
    out: dict[str, Any] = {}
    for old, new in RENAMED.items():
        if new in names and prefix + old in given:
            node.get_logger().warning(
                f'parameter {prefix + old} is deprecated: use {prefix + new} (the old name is '
                f'read for one release)')
            out[new] = given[prefix + old].value
    return out


def declare_config(node: Any, cls: type[T], *, prefix: str = '',
                   overrides: dict[str, Any] | None = None,
                   live: tuple[Collection[str], Callable[[T], None]] | None = None) -> T:
    """Declare one parameter per field of `cls`, then build and validate the config.

    Also registers the run-time hook (module docstring): changes of these parameters are
    validated, applied through ``live`` for the fields it names, refused otherwise.

    Args:
        node: the rclpy Node.
        cls: a frozen dataclass whose fields have defaults.
        prefix: parameter name prefix (e.g. 'camera.').
        overrides: values replacing the dataclass defaults before declaration (e.g. from a
            scenario); ROS parameters (params file, command line) still win.
        live: (field names, apply): the fields the node can change while it runs, and the
            callback that receives the new validated config after such a change was set.

    Raises:
        ParameterError: a value fails the dataclass's validation (named in the message).
    """
    import yaml

    overrides = overrides or {}
    defaults: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if f.default is not dataclasses.MISSING:
            defaults[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            defaults[f.name] = f.default_factory()  # type: ignore[misc]
        else:
            raise ParameterError(f'{cls.__name__}.{f.name} has no default')
    old_names = _deprecated_overrides(node, prefix, defaults)
    live_fields = frozenset(live[0]) if live is not None else frozenset()
    kwargs: dict[str, Any] = {}
    for name, field_default in defaults.items():
        default = overrides.get(name, field_default)
        default = old_names.get(name, default)
        is_dict = isinstance(default, dict)
        ros_default = yaml.safe_dump(default) if is_dict else _ros_default(default)
        when = 'settable at run time' if name in live_fields else 'read at start-up'
        desc = ParameterDescriptor(description=f'{cls.__name__}.{name} ({when})')
        if isinstance(ros_default, list) and not ros_default:
            # An empty default carries no element type: our array fields are float arrays.
            from rclpy.parameter import Parameter
            value = node.declare_parameter(prefix + name, Parameter.Type.DOUBLE_ARRAY,
                                           desc).value or []
        else:
            value = node.declare_parameter(prefix + name, ros_default, desc).value
        kwargs[name] = _from_ros(value, default)
    try:
        config = cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f'{node.get_name()}: bad parameter: {exc}') from exc
    watch_config(node, cls, config, prefix=prefix, live=live)
    return config


def watch_config(node: Any, cls: type[T], config: T, *, prefix: str = '',
                 live: tuple[Collection[str], Callable[[T], None]] | None = None) -> None:
    """Register the run-time hook of a config's parameters (module docstring).

    :func:`declare_config` calls it; a node that declares its parameters itself calls it
    after building its config. The on-set callback validates a change of these parameters
    by building `cls` with it and refuses a bad value (the dataclass's message) or a field
    not in ``live`` (read at start-up only); the post-set callback hands the new config to
    ``live``'s callback. Other parameters of the node are left to their own callbacks.
    """
    defaults = {f.name: getattr(config, f.name) for f in dataclasses.fields(cls) if f.init}
    live_fields = frozenset(live[0]) if live is not None else frozenset()
    apply = live[1] if live is not None else None
    state = {'config': config, 'pending': None}
    ours = {prefix + name: name for name in defaults}

    def on_set(params: list[Any]) -> SetParametersResult:
        changes = {ours[p.name]: p.value for p in params if p.name in ours}
        if not changes:
            return SetParametersResult(successful=True)
        fixed = sorted(set(changes) - live_fields)
        try:
            values = {f: getattr(state['config'], f) for f in defaults}
            values.update({f: _from_ros(v, defaults[f]) for f, v in changes.items()})
            new = cls(**values)
        except Exception as exc:  # noqa: BLE001 (each config has its own *Error; never crash
            # the parameter service: the refusal carries the message)
            return SetParametersResult(successful=False,
                                       reason=f'{node.get_name()}: bad parameter: {exc}')
        if fixed:
            return SetParametersResult(
                successful=False,
                reason=f'{node.get_name()}: {", ".join(prefix + f for f in fixed)} '
                       f'{"is" if len(fixed) == 1 else "are"} read at start-up only: '
                       f'restart the node with the new value')
        state['pending'] = new
        return SetParametersResult(successful=True)

    def post_set(params: list[Any]) -> None:
        new = state['pending']
        if new is None or not any(p.name in ours for p in params):
            return
        state['config'], state['pending'] = new, None
        if apply is not None:
            apply(new)

    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(post_set)
