"""Scenario files (config/scenarios/*.yaml, docs/scenario_format.md): load and validate.

A scenario names the operator path, the obstacles and camera, the follower's initial
configuration and controller overrides. The sections are validated here (shape and
types); each section's own parser (paths, obstacles, configs) validates its content and
names the bad field.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Any

from cell.core.cell_config import config_dir, load_yaml
from cell.core.obstacles import Obstacle, obstacles_from_config


class ScenarioError(ValueError):
    """A scenario is missing or malformed; the message names the file and the field."""


_TOP_KEYS = {'name', 'description', 'duration_s', 'leader', 'follower', 'controller',
             'camera', 'obstacles', 'plant'}


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario (see docs/scenario_format.md)."""

    name: str
    path: Path
    description: str
    duration_s: float
    leader: dict[str, Any]
    follower_initial: Any
    controller: dict[str, Any] = field(default_factory=dict)
    camera: dict[str, Any] = field(default_factory=dict)
    plant: dict[str, Any] = field(default_factory=dict)
    obstacles: tuple[Obstacle, ...] = ()
    raw: dict[str, Any] = field(default_factory=dict)

    def obstacle_fields(self) -> dict[int, str]:
        """Obstacle id -> repulsive field ('distance' | 'ttc')."""
        return {o.id: o.field for o in self.obstacles}


def scenario_path(name_or_file: str | Path) -> Path:
    """A scenario name (config/scenarios/<name>.yaml) or a file path -> the file."""
    p = Path(name_or_file)
    if p.suffix in ('.yaml', '.yml') and p.exists():
        return p
    cand = config_dir() / 'scenarios' / f'{name_or_file}.yaml'
    if cand.exists():
        return cand
    known = sorted(f.stem for f in (config_dir() / 'scenarios').glob('*.yaml'))
    raise ScenarioError(f'no scenario {str(name_or_file)!r} (a file, or one of: '
                        f'{", ".join(known)})')


def list_scenarios() -> list[str]:
    """Names of the scenarios shipped in config/scenarios."""
    return sorted(f.stem for f in (config_dir() / 'scenarios').glob('*.yaml'))


def _mapping(d: Any, key: str, where: str) -> dict[str, Any]:
    v = d.get(key, {})
    if v is None:
        return {}
    if not isinstance(v, dict):
        raise ScenarioError(f'{where}: {key} must be a mapping, got {v!r}')
    return v


def load_scenario(name_or_file: str | Path) -> Scenario:
    """Load and validate a scenario by name or path."""
    path = scenario_path(name_or_file)
    where = str(path)
    try:
        d = load_yaml(path)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from exc
    if not isinstance(d, dict):
        raise ScenarioError(f'{where}: top level must be a mapping')
    unknown = sorted(set(d) - _TOP_KEYS)
    if unknown:
        raise ScenarioError(f'{where}: unknown key {unknown[0]!r} (allowed: '
                            f'{", ".join(sorted(_TOP_KEYS))})')
    name = d.get('name', path.stem)
    if not isinstance(name, str) or not name:
        raise ScenarioError(f'{where}: name must be a non-empty string')
    if name != path.stem:  # runs, bags and reports are named by one or the other
        raise ScenarioError(f'{where}: name {name!r} differs from the file name '
                            f'{path.stem!r} (rename one of them)')
    try:
        duration = float(d.get('duration_s', 20.0))
    except (TypeError, ValueError):
        raise ScenarioError(f'{where}: duration_s must be a number, got '
                            f'{d.get("duration_s")!r}') from None
    if not (math.isfinite(duration) and duration > 0.0):
        raise ScenarioError(f'{where}: duration_s must be a finite time > 0 s, got {duration}')
    leader = _mapping(d, 'leader', where)
    if 'path' not in leader:
        raise ScenarioError(f'{where}: leader.path is missing')
    follower = _mapping(d, 'follower', where)
    try:
        obstacles = tuple(obstacles_from_config(d.get('obstacles') or []))
    except ValueError as exc:
        raise ScenarioError(f'{where}: {exc}') from exc
    return Scenario(
        name=name, path=path, description=str(d.get('description', '')).strip(),
        duration_s=duration, leader=leader, follower_initial=follower.get('initial',
                                                                          'elbow_up'),
        controller=_mapping(d, 'controller', where), camera=_mapping(d, 'camera', where),
        plant=_mapping(d, 'plant', where), obstacles=obstacles, raw=d)
