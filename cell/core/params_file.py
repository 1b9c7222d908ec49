"""Read a node's section of a standard ROS 2 params file (the core configs' loader).

One params file per concern in config/ (STYLE.md): `/**:` for shared keys, `/<node>:` per
node, each holding `ros__parameters`. The core `*Config` dataclasses read their node's
section with this, so the offline simulator and the nodes use the same files.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml


def read_params_file(path: str | Path, node: str, known: set[str] | None = None, *,
                     error: type[Exception] = ValueError) -> dict[str, Any]:
    """The ros__parameters of `node` in a ROS params file, merged over the `/**` section.

    Keys of the shared `/**` section not in `known` (e.g. use_sim_time) are dropped; the
    node's own section (`node` or `/node`) is taken whole (unknown keys are the caller's
    error to report).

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
    for key in ('/**', node, f'/{node}'):
        sec = doc.get(key)
        if sec is None:
            continue
        if not isinstance(sec, dict) or not isinstance(sec.get('ros__parameters', {}), dict):
            raise error(f'{path}: {key} must hold a ros__parameters mapping')
        params = dict(sec.get('ros__parameters') or {})
        if key == '/**' and known is not None:
            params = {k: v for k, v in params.items() if k in known}
        out.update(params)
    return out
