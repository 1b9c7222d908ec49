"""Cell layout (config/cell.yaml): robot descriptions, base poses, synchronization offset."""

from __future__ import annotations

from dataclasses import dataclass
import math
import os
from pathlib import Path
import sys
from typing import Any

import numpy as np
import yaml

from cell.core.transforms import pose_from_xyz_rpy


class CellConfigError(ValueError):
    """A cell configuration file is missing or has a bad field (named in the message)."""


PACKAGE = 'leader_follower_cell'


def share_dir() -> Path:
    """The package's data directory: the one holding config/, bags/ and launch/.

    In order: the parent of `LFC_CONFIG_DIR` when it is set; the source tree (this module
    imported from a checkout or an editable / `--symlink-install` build: the tree that
    holds `package.xml` and `config/`); else the ament share directory of an installed
    package (`ament_index_python.get_package_share_directory`, found through
    `AMENT_PREFIX_PATH`, i.e. a sourced colcon install), else `<sys.prefix>/share/<pkg>`
    (a plain `pip install` of the package, which puts the data_files there).

    Raises:
        CellConfigError: neither a source tree, an ament index entry nor a share directory
            holding config/ was found (the message says where it looked).
    """
    env = os.environ.get('LFC_CONFIG_DIR')
    if env:
        return Path(env).parent
    src = Path(__file__).resolve().parents[2]
    if (src / 'package.xml').is_file() and (src / 'config').is_dir():
        return src
    looked = [str(src)]
    try:
        from ament_index_python.packages import (PackageNotFoundError,
                                                 get_package_share_directory)
    except ImportError:  # no ament_index_python: a plain pip install
        pass
    else:
        try:
            return Path(get_package_share_directory(PACKAGE))
        except (PackageNotFoundError, EnvironmentError):  # (not found / AMENT_PREFIX_PATH unset)
            looked.append(f'the ament index (AMENT_PREFIX_PATH='
                          f'{os.environ.get("AMENT_PREFIX_PATH", "")!r})')
    pip = Path(sys.prefix) / 'share' / PACKAGE
    if (pip / 'config').is_dir():
        return pip
    looked.append(str(pip))
    raise CellConfigError(f'{PACKAGE}: no config/ found (looked in {", ".join(looked)}); '
                          f'source the colcon install (install/setup.bash) or set '
                          f'LFC_CONFIG_DIR')


def config_dir() -> Path:
    """Directory of the package's config/ data.

    `LFC_CONFIG_DIR` when set; else `share_dir() / 'config'` (the source tree's config/,
    or `share/leader_follower_cell/config` of a colcon or pip install).
    """
    env = os.environ.get('LFC_CONFIG_DIR')
    if env:
        return Path(env)
    return share_dir() / 'config'


def resolve(path: str | Path) -> Path:
    """Resolve a path relative to config_dir() unless it is absolute or exists as given."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    return config_dir() / p


def load_yaml(path: str | Path) -> Any:
    """Load a YAML file, raising CellConfigError with the path on any failure."""
    p = resolve(path)
    try:
        with open(p, encoding='utf-8') as f:
            return yaml.safe_load(f)
    except (OSError, yaml.YAMLError) as exc:
        raise CellConfigError(f'cannot read {p}: {exc}') from exc


def _vec(d: dict, key: str, where: str, n: int = 3) -> np.ndarray:
    if key not in d:
        raise CellConfigError(f'{where}.{key} is missing')
    try:
        v = np.asarray(d[key], dtype=float)
    except (TypeError, ValueError):
        raise CellConfigError(f'{where}.{key} must be {n} finite numbers, got '
                              f'{d[key]!r}') from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise CellConfigError(f'{where}.{key} must be {n} finite numbers, got {d[key]!r}')
    return v


@dataclass(frozen=True)
class RobotPlacement:
    """One robot of the cell: description files, base pose in the world, tool frame."""

    name: str
    urdf: Path
    capsules: Path
    base_pose: np.ndarray
    ee_frame: str


@dataclass(frozen=True)
class CellConfig:
    """The cell: leader and follower placements and the synchronization offset (4x4)."""

    leader: RobotPlacement
    follower: RobotPlacement
    sync_offset: np.ndarray

    def __post_init__(self) -> None:
        """Validate that the offset is a rigid transform."""
        R = self.sync_offset[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-9):
            raise CellConfigError('sync_offset rotation is not orthonormal')


def _placement(d: Any, name: str) -> RobotPlacement:
    if not isinstance(d, dict):
        raise CellConfigError(f'{name} must be a mapping')
    for key in ('urdf', 'capsules', 'ee_frame'):
        if not isinstance(d.get(key), str):
            raise CellConfigError(f'{name}.{key} must be a string')
    return RobotPlacement(
        name=name,
        urdf=resolve(d['urdf']),
        capsules=resolve(d['capsules']),
        base_pose=pose_from_xyz_rpy(_vec(d, 'base_xyz_m', name), _vec(d, 'base_rpy_rad', name)),
        ee_frame=d['ee_frame'],
    )


def load_cell_config(path: str | Path = 'cell.yaml') -> CellConfig:
    """Load and validate config/cell.yaml (or another file of that shape)."""
    d = load_yaml(path)
    if not isinstance(d, dict):
        raise CellConfigError(f'{path}: top level must be a mapping')
    off = d.get('sync_offset')
    if not isinstance(off, dict):
        raise CellConfigError('sync_offset must be a mapping with xyz_m and rpy_rad')
    return CellConfig(
        leader=_placement(d.get('leader'), 'leader'),
        follower=_placement(d.get('follower'), 'follower'),
        sync_offset=pose_from_xyz_rpy(_vec(off, 'xyz_m', 'sync_offset'),
                                      _vec(off, 'rpy_rad', 'sync_offset')),
    )


DEG = math.pi / 180.0
