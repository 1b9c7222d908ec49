"""Read a node's section of a standard ROS 2 params file (the core configs' loader).

One params file per node in config/, keyed `/**:` (it applies to the node it is given to, in
any namespace and under any node name); a file may also hold `<node>:`, `/<node>:` or
`/**/<node>:` sections, each holding `ros__parameters`, merged in that order over `/**`. The
core `*Config` dataclasses read their node's section with this, so the offline simulator and
the nodes use the same files.

:data:`RENAMED` maps the parameter names of the old unit-suffix convention to the current one
(one convention across nodes: `_per_s`, `_per_s2`, `_mps`, `_mps2`, `_radps`, `_radps2`); an
old name is read for one release with a DeprecationWarning.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any
import warnings

import yaml

# old name -> new name (the unit-suffix convention of follower_controller; read for one release)
RENAMED: dict[str, str] = {
    'kp_pos_1_s2': 'kp_pos_per_s2',
    'kd_pos_1_s': 'kd_pos_per_s',
    'kp_rot_1_s2': 'kp_rot_per_s2',
    'kd_rot_1_s': 'kd_rot_per_s',
    'max_accel_m_s2': 'max_accel_mps2',
    'max_angular_accel_rad_s2': 'max_angular_accel_radps2',
    'joint_damping_1_s': 'joint_damping_per_s',
    'hold_damping_1_s': 'hold_damping_per_s',
    'coulomb_smoothing_rad_s': 'coulomb_smoothing_radps',
    'limit_stop_omega_rad_s': 'limit_stop_omega_radps',
    'teleop_max_linear_m_s': 'teleop_max_linear_mps',
    'teleop_max_angular_rad_s': 'teleop_max_angular_radps',
}


def renamed(params: dict[str, Any], where: str) -> dict[str, Any]:
    """`params` with the old names of :data:`RENAMED` replaced (a DeprecationWarning each).

    A value under the new name wins over one under the old name.
    """
    out = dict(params)
    for old, new in RENAMED.items():
        if old in out:
            warnings.warn(f'{where}: parameter {old} is deprecated, use {new} (the old name is '
                          f'read for one release)', DeprecationWarning, stacklevel=3)
            value = out.pop(old)
            out.setdefault(new, value)
    return out


def node_sections(node: str) -> tuple[str, ...]:
    """The section keys of a params file that apply to `node`, lowest precedence first."""
    return ('/**', '**', node, f'/{node}', f'/**/{node}')


def read_params_file(path: str | Path, node: str, known: set[str] | None = None, *,
                     error: type[Exception] = ValueError) -> dict[str, Any]:
    """The ros__parameters of `node` in a ROS params file, merged over the `/**` section.

    Keys of the shared `/**` section not in `known` (e.g. use_sim_time) are dropped; the
    node's own section (`node`, `/node` or `/**/node`) is taken whole (unknown keys are the
    caller's error to report). Old parameter names (:data:`RENAMED`) are read as the new ones.

    Raises:
        error: unreadable file or a malformed section (the message names it).
    """
    try:
        with open(path, encoding='utf-8') as f:
            doc = yaml.safe_load(f) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise error(f'cannot read params file {path}: {exc}') from exc
    if not isinstance(doc, dict):
        raise error(f'{path}: top level must be a mapping')
    out: dict[str, Any] = {}
    for key in node_sections(node):
        sec = doc.get(key)
        if sec is None:
            continue
        if not isinstance(sec, dict) or not isinstance(sec.get('ros__parameters', {}), dict):
            raise error(f'{path}: {key} must hold a ros__parameters mapping')
        params = renamed(dict(sec.get('ros__parameters') or {}), f'{path}: {key}')
        if key in ('/**', '**') and known is not None:
            params = {k: v for k, v in params.items() if k in known}
        out.update(params)
    return out
