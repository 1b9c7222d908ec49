"""The layers, checked on what a fresh interpreter actually loads (sys.modules), not on a grep.

- ``cell`` is the foundation: importing every module of it (each subpackage and extension too)
  loads no node package and nothing of the composition;
- each node shell loads only ``cell`` and its own package (its core), nothing of another node
  package and nothing of the composition (``leader_follower_cell``);
- no import statement anywhere in those files, also inside a function (what the node runs only
  when it starts, which an import of the module does not reach), names a package above it.

Each probe runs in its own subprocess, so modules the test session already holds cannot hide an
edge or invent one.
"""

from __future__ import annotations

import ast
import json
from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
NODE_PACKAGES = ('follower_controller', 'leader_sim', 'plant_sim')
COMPOSITION = 'leader_follower_cell'
PROJECT = ('cell', *NODE_PACKAGES, COMPOSITION)
NODE_SHELLS = ('follower_controller.controller_node', 'leader_sim.teleop_node',
               'leader_sim.replay_node', 'leader_sim.keyboard_teleop', 'plant_sim.camera_node',
               'plant_sim.plant_node')

# Imports the named modules (``cell``: every module of the package, found by pkgutil), then
# prints them and every project module in sys.modules.
_PROBE = '''
import importlib, json, pkgutil, sys
names = sys.argv[1:]
if names == ['cell']:
    import cell
    names = ['cell'] + [m.name for m in pkgutil.walk_packages(cell.__path__, 'cell.')]
for name in names:
    importlib.import_module(name)
project = {PROJECT!r}
print(json.dumps({{'imported': names,
                  'loaded': sorted(m for m in sys.modules if m.split('.')[0] in project)}}))
'''.format(PROJECT=PROJECT)


def _loaded(*modules: str) -> tuple[list[str], list[str]]:
    """(modules imported, project modules in sys.modules) of a fresh interpreter."""
    r = subprocess.run([sys.executable, '-c', _PROBE, *modules], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    return out['imported'], out['loaded']


def _packages(modules: list[str]) -> set[str]:
    return {m.split('.')[0] for m in modules}


def test_every_cell_module_loads_no_node_package_and_no_composition():
    imported, loaded = _loaded('cell')
    # the walk imported every source file of the package, and the compiled step
    on_disk = {'.'.join(f.relative_to(ROOT).with_suffix('').parts).removesuffix('.__init__')
               for f in (ROOT / 'cell').rglob('*.py')}
    assert on_disk <= set(imported), sorted(on_disk - set(imported))
    assert {'cell.node_runtime', 'cell.core.records', 'cell.core._pin_dynamics'} <= set(imported)
    above = sorted(m for m in loaded if m.split('.')[0] != 'cell')
    assert not above, f'importing cell loads {above}'


@pytest.mark.parametrize('module', NODE_SHELLS)
def test_a_node_shell_loads_only_cell_and_its_own_package(module):
    own = module.split('.')[0]
    _, loaded = _loaded(module)
    assert module in loaded
    others = sorted(m for m in loaded if m.split('.')[0] not in ('cell', own))
    assert not others, f'{module} loads {others}'


def test_the_probe_sees_an_edge_through_another_module():
    """The probe itself finds transitive imports (a test that can fail): the composition's
    assembly loads all three node packages through modules it imports."""
    _, loaded = _loaded(f'{COMPOSITION}.assembly')
    assert _packages(loaded) == set(PROJECT)
    assert 'plant_sim.core.world' in loaded and 'leader_sim.core.paths' in loaded


def _imports(path: Path) -> list[str]:
    """Every module an import statement of the file names, at any depth (function-level too)."""
    names = []
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'), filename=str(path))):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return names


def _upward(package: str) -> dict[str, list[str]]:
    """Imports, in any file of `package`, of a project package it must not use."""
    allowed = {'cell'} | ({package} if package != 'cell' else set())
    bad = {}
    for f in sorted((ROOT / package).rglob('*.py')):
        names = [n for n in _imports(f) if n.split('.')[0] in PROJECT
                 and n.split('.')[0] not in allowed]
        if names:
            bad[str(f.relative_to(ROOT))] = names
    return bad


@pytest.mark.parametrize('package', ('cell', *NODE_PACKAGES))
def test_no_import_statement_reaches_above_its_layer(package):
    """Also the imports a node runs only when it starts (inside __init__)."""
    assert not _upward(package)


def test_the_import_scan_finds_a_function_level_import(tmp_path, monkeypatch):
    """The scan sees an import inside a function (a test that can fail)."""
    pkg = tmp_path / 'plant_sim'
    pkg.mkdir()
    (pkg / 'x_node.py').write_text('def f():\n    from leader_sim.core.paths import p\n')
    monkeypatch.setattr(sys.modules[__name__], 'ROOT', tmp_path)
    assert _upward('plant_sim') == {'plant_sim/x_node.py': ['leader_sim.core.paths']}
