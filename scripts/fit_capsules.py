#!/usr/bin/env python3
"""Fit the controller's capsules to the robot's collision shapes; derive its self pairs.

Writes config/robots/kr16_capsules.yaml (the file `cell.core.robot.load_capsules` reads):

- ``capsules``: a cover of every body's `<collision>` shapes (the convex KR 16-2 meshes and
  the camera-tool cylinder, `cell.core.robot_shape.load_robot_shape`), both ends of each
  capsule on one link: every shape point lies at least ``--margin-m`` inside the union of
  its body's capsules (`cell.core.capsule_fit`: one capsule per body, then plane cuts
  (and, for the gap, crosses of two planes) into convex pieces while the total of the
  moving bodies stays <= ``--max-capsules``). ``--objective gap`` (the default): each
  capsule and cut minimise the largest distance of a capsule point from its piece (the
  capsule's bulge beyond the mesh, which the controller reads as a contact), a cut is made
  while it lowers its body's largest gap by ``--min-gap-gain-mm``; ``--objective volume``:
  least volume, a cut while it saves ``--min-gain-l``. The per-body largest gap on the
  meshes (coal, sampled) is logged and written in the header. The fixed base gets
  ``--base-capsules`` of its own, marked ``self_only: true`` and written last: they serve
  only the arm's self pairs (the base stands on the floor; it is no obstacle the
  controller could move away from, and the leader is not checked against it).
- ``self_pairs``: as MoveIt's setup assistant derives its collision matrix on the real
  geometry, a capsule pair on the non-adjacent bodies (A, B) is checked iff some mesh pair
  of A and B comes within ``--touch-m`` (10 mm) anywhere in the joint-space sampling
  (`capsule_fit.capsule_pair_rule`). Capsules overlapping where the meshes never come that
  close are false contacts and are not checked. ``shape_self_pairs``: the mesh pairs that
  come within ``--never-m`` (the plant's ground-truth monitor,
  `robot_shape.load_shape_self_pairs`; it measures every non-adjacent mesh pair anyway, so
  a wrong sample-based claim is seen there). Sampling: ``--samples`` uniform samples
  within the limits, ``--corner-samples`` at each corner of the limits of A2..A6,
  Nelder-Mead refinement from the closest samples; adjacent pairs excluded, mesh pairs in
  contact at every sample 'always' (not checked). The comments give, per capsule pair,
  the capsules' minimum distance and the governing (smallest) mesh minimum distance.

``--check`` fits nothing: it verifies that the file still covers the shapes of the URDF by
its stated margin (the base's capsules self_only, the others not) and that a fresh sampling
(``--check-samples``) finds no mesh pair closer than ``never_m`` missing from
shape_self_pairs, no capsule pair whose meshes come within ``touch_m`` missing from
self_pairs, and no listed capsule pair whose meshes stay beyond ``never_m``; exit status 1
if not.

Run: nice -n 10 .venv/bin/python scripts/fit_capsules.py   (about 10-15 min on one core)
     .venv/bin/python scripts/fit_capsules.py --check     (a few seconds)
"""

from __future__ import annotations

import argparse
import concurrent.futures
import datetime
import math
from pathlib import Path
import shlex
import sys
import time

import numpy as np
import pinocchio as pin
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from cell.core import capsule_fit as cf  # noqa: E402
from cell.core.robot import load_capsules, RobotModel  # noqa: E402
from cell.core.robot_shape import (adjacent_joints, BodyShape, body_joints,  # noqa: E402
                                   load_robot_shape, load_shape_self_pairs)

DEFAULT_URDF = REPO / 'config' / 'robots' / 'kr16.urdf'
DEFAULT_OUT = REPO / 'config' / 'robots' / 'kr16_capsules.yaml'
# The capsules' names by the body's link: the roles of the earlier hand-made set.
ROLE_NAMES = {'base_link': 'base', 'link_1': 'column', 'link_2': 'upper_arm',
              'link_3': 'forearm', 'link_4': 'forearm_a4', 'link_5': 'wrist', 'link_6': 'tool'}
ROLE_NOTES = {'base': 'the fixed base (base_link), self pairs only',
              'column': 'A1 turret and A2 drive (link_1)',
              'upper_arm': 'A2 axis -> A3 axis (link_2)',
              'forearm': 'A3 housing, A4-A6 drives (link_3)',
              'forearm_a4': 'the arm tube A4 turns, up to the wrist fork (link_4)',
              'wrist': 'A5 wrist body (link_5)',
              'tool': 'flange and camera tool (link_6, camera_tool)'}


class FitCapsulesError(RuntimeError):
    """The fit or the check cannot be done (the message says why)."""


def _log(msg: str) -> None:
    print(msg, flush=True)


def _is_fixed(model: pin.Model, link: str) -> bool:
    """True if the link is on the fixed base (parent joint 0, the universe)."""
    return model.frames[model.getFrameId(link)].parentJoint == 0


def _groups(model: pin.Model, shapes: tuple[BodyShape, ...]
            ) -> tuple[list[cf.ShapeGroup], list[cf.ShapeGroup]]:
    """Shape groups of the bodies a joint moves, and of the fixed base."""
    groups = cf.shape_groups(model, shapes, ROLE_NAMES)
    return ([g for g in groups if not _is_fixed(model, g.link)],
            [g for g in groups if _is_fixed(model, g.link)])


def _name_capsules(covers: list[cf.LinkCover], *, self_only: bool = False
                   ) -> list[cf.NamedCapsule]:
    """Names: the body's role for its largest capsule, role_2, role_3 ... for the others."""
    out = []
    for cover in covers:
        order = sorted(range(len(cover.capsules)),
                       key=lambda i: -cover.capsules[i].volume_m3)
        rank = {i: r for r, i in enumerate(order)}
        for i, c in enumerate(cover.capsules):
            name = cover.group.name if rank[i] == 0 else f'{cover.group.name}_{rank[i] + 1}'
            out.append(cf.NamedCapsule(name, cover.group.link, c, cover.group.shapes,
                                       self_only))
    return out


def _num(x: float) -> str:
    return repr(round(float(x), 4) + 0.0)


def _vec(v: np.ndarray) -> str:
    return '[' + ', '.join(_num(x) for x in v) + ']'


def _pair_note(rule: cf.PairRule, capsule_min_m: float) -> str:
    """'capsules -21.1 mm, meshes 15.9 mm (link_4~link_6)' for a capsule pair's comment."""
    mesh = ('no mesh pair' if rule.governing is None else
            f'meshes {rule.mesh_min_m * 1e3:.1f} mm ({rule.governing[0]}~{rule.governing[1]})')
    return f'capsules {capsule_min_m * 1e3:.1f} mm, {mesh}'


def _write_yaml(path: Path, *, command: str, margin_m: float, pair_cfg: cf.SelfPairConfig,
                n_samples: int, caps: list[cf.NamedCapsule], depth: dict[str, float],
                gap: dict[str, float], shape_study: cf.PairStudy,
                cap_study: cf.CapsulePairStudy, shape_volume_m3: float,
                objective: str) -> None:
    today = datetime.date.today().isoformat()
    cs, ss = cap_study.study, shape_study
    moving = [c for c in caps if not c.self_only]
    total = sum(c.capsule.volume_m3 for c in moving)
    L = [
        '# GENERATED by scripts/fit_capsules.py -- do not edit by hand; rerun the script.',
        f'# Command: {command}',
        f'# Date: {today}',
        "# Margin: every vertex of the URDF's <collision> shapes (hence, the shapes being",
        f'#   convex, every point of them) lies >= {margin_m * 1e3:.1f} mm inside the union of '
        "its body's capsules.",
        f'#   Capsule volume {total * 1e3:.1f} l for {shape_volume_m3 * 1e3:.1f} l of shapes '
        'on the moving bodies.',
        *(['# Objective: gap (each capsule and each cut minimise the largest distance of a',
            "#   capsule point from its piece's hull, capsule_fit.HullGap)."]
          if objective == 'gap' else
          ['# Objective: volume (each capsule and each cut minimise the capsule volume).']),
        "#   Largest gap of a body's capsules from its shapes (coal, sampled):",
        '#   ' + ', '.join(f'{link} {g * 1e3:.0f} mm' for link, g in gap.items()) + '.',
        '#   The fixed base has self_only capsules (last): they serve only the self pairs',
        '#   (the arm against its own base), never obstacles or the leader.',
        f'# Self pairs: {n_samples} joint-space samples within the limits ({pair_cfg.samples} '
        f'uniform, {pair_cfg.corner_count} at the',
        f'#   limit corners of joints {[j + 1 for j in pair_cfg.corner_joints]}), Nelder-Mead '
        'refinement from the closest samples, seed '
        f'{pair_cfg.seed}; adjacent bodies excluded.',
        '#   self_pairs (the controller, as MoveIt derives its matrix on the real geometry):',
        '#   a capsule pair on bodies (A, B) is checked iff a MESH pair of A and B comes within',
        f'#   touch_m = {pair_cfg.touch_m * 1e3:.0f} mm anywhere; capsule overlaps where the '
        'meshes never come',
        '#   that close are false contacts, not checked. shape_self_pairs (the ground-truth',
        f'#   monitor): the mesh pairs within never_m = {pair_cfg.never_m * 1e3:.0f} mm.',
        f'#   capsule pairs: {cap_study.counts()}; mesh pairs: {ss.counts()}.',
        '# Each capsule is the segment point_a-point_b, both fixed in the frame of link_a =',
        '# link_b (coordinates [m]), swept by a ball of radius_m. The controller avoids with',
        "# them (thesis 4.2); the plant's ground-truth monitor measures on the meshes and",
        '# checks shape_self_pairs (plus every non-adjacent mesh pair).',
        'fit:',
        f'  margin_m: {_num(margin_m)}',
        f'  never_m: {_num(pair_cfg.never_m)}',
        f'  touch_m: {_num(pair_cfg.touch_m)}',
        f'  samples: {n_samples}',
        f'  seed: {pair_cfg.seed}',
        f'  date: "{today}"',
        'capsules:',
    ]
    for nc in caps:
        c = nc.capsule
        role = ROLE_NOTES.get(nc.name.rsplit('_', 1)[0] if nc.name not in ROLE_NOTES
                              else nc.name, nc.link)
        L += [f'  - name: {nc.name}          # {role}: r {c.radius_m * 1e3:.1f} mm, length '
              f'{c.length_m * 1e3:.1f} mm, {c.volume_m3 * 1e3:.2f} l; '
              f'smallest vertex depth of the body {depth[nc.link] * 1e3:.2f} mm, largest '
              f'gap {gap[nc.link] * 1e3:.0f} mm',
              f'    link_a: {nc.link}',
              f'    point_a: {_vec(c.a)}',
              f'    link_b: {nc.link}',
              f'    point_b: {_vec(c.b)}',
              f'    radius_m: {_num(c.radius_m)}']
        if nc.self_only:
            L.append('    self_only: true')
    L.append('self_pairs:            # min distance over the samples: capsules, governing meshes')
    for k, p in enumerate(cs.pairs):
        if cap_study.rule[k].kind == 'checked':
            L.append(f'  - [{p[0]}, {p[1]}]    # '
                     + _pair_note(cap_study.rule[k], cs.min_distance_m[k]))
    for kind, why in (('apart', f'meshes never within touch_m = {pair_cfg.touch_m * 1e3:.0f} '
                                'mm'),
                      ('always', 'meshes in contact at every sample')):
        rows = [k for k in range(len(cs.pairs)) if cap_study.rule[k].kind == kind]
        if rows:
            L.append(f'# capsule pairs not checked ({why}):')
            L += [f'#   {cs.pairs[k][0]}~{cs.pairs[k][1]}: '
                  + _pair_note(cap_study.rule[k], cs.min_distance_m[k]) for k in rows]
    L.append('shape_self_pairs:      # mesh pairs: min distance over the samples [mm]')
    for k, p in enumerate(ss.pairs):
        if ss.kind[k] == 'checked':
            L.append(f'  - [{p[0]}, {p[1]}]    # {ss.min_distance_m[k] * 1e3:.1f}')
    for kind in ('always', 'never'):
        rows = [(p, ss.min_distance_m[k]) for k, p in enumerate(ss.pairs) if ss.kind[k] == kind]
        if rows:
            L.append(f'# mesh pairs not checked ({kind}): '
                     + ', '.join(f'{a}~{b} {d * 1e3:.0f}' for (a, b), d in rows))
    if cap_study.uncovered:
        L.append('# mesh pairs within touch_m no capsule pair stands for (a body without '
                 'capsules): ' + ', '.join(f'{a}~{b}' for a, b in cap_study.uncovered))
    text = '\n'.join(L) + '\n'
    yaml.safe_load(text)  # a malformed file is never written
    path.write_text(text, encoding='utf-8')


def _body_depths(model: pin.Model, shapes: tuple[BodyShape, ...],
                 caps: list[cf.NamedCapsule]) -> dict[str, float]:
    """Smallest depth of a body's shape points in its capsules, by the body's link [m]."""
    out = {}
    moving, fixed = _groups(model, shapes)
    for g in moving + fixed:
        mine = [nc.capsule for nc in caps if nc.link == g.link]  # fitted in g.link's frame
        out[g.link] = float(cf.union_depth(g.points, mine).min()) if mine else -math.inf
    return out


def _in_frame(model: pin.Model, src: str, dst: str, c: cf.Capsule
              ) -> tuple[np.ndarray, np.ndarray, float]:
    T = cf.link_to_link(model, src, dst)
    return T[:3, :3] @ c.a + T[:3, 3], T[:3, :3] @ c.b + T[:3, 3], c.radius_m


def _log_pairs(cap_study: cf.CapsulePairStudy) -> None:
    cs = cap_study.study
    for k, p in enumerate(cs.pairs):
        _log(f'  {p[0]:>12s} ~ {p[1]:<12s} {cap_study.rule[k].kind:8s} '
             + _pair_note(cap_study.rule[k], cs.min_distance_m[k])
             + f'; capsules overlap {cs.collision_fraction[k]:6.2%}, meshes apart while they '
             f'do {cap_study.false_overlap_fraction[k]:6.2%}')
    stuck = [p for k, p in enumerate(cs.pairs)
             if cap_study.rule[k].kind == 'checked' and cs.collision_fraction[k] >= 1.0]
    if stuck:
        _log(f'WARNING: checked capsule pairs overlapping at every sample: {stuck}')


def fit(args: argparse.Namespace) -> int:
    """Fit, study, write (module docstring)."""
    t0 = time.monotonic()
    urdf, out = Path(args.urdf), Path(args.out)
    shapes = load_robot_shape(urdf)
    model = pin.buildModelFromUrdf(str(urdf))
    groups, fixed = _groups(model, shapes)
    if args.max_capsules < len(groups):
        raise FitCapsulesError(f'--max-capsules {args.max_capsules}: the robot has '
                               f'{len(groups)} moving bodies, each needs a capsule')
    if args.base_capsules < 1:
        raise FitCapsulesError(f'--base-capsules must be >= 1, got {args.base_capsules}')
    fit_cfg = cf.FitConfig(margin_m=args.margin_m, seed=args.seed, objective=args.objective)
    gains = dict(min_gain_m3=args.min_gain_l * 1e-3, min_gap_gain_m=args.min_gap_gain_mm * 1e-3)
    n_base = args.base_capsules * len(fixed)
    # the moving bodies and the base are independent fits: two processes
    with concurrent.futures.ProcessPoolExecutor(max_workers=2 if fixed else 1) as pool:
        moving_job = pool.submit(cf.fit_covers, groups, [args.max_capsules], fit_cfg,
                                 log=_log, **gains)
        base_job = (pool.submit(cf.fit_covers, fixed, [n_base], fit_cfg, log=_log, **gains)
                    if fixed else None)
        covers = moving_job.result()[args.max_capsules]
        caps = _name_capsules(covers)
        if base_job is not None:
            base = base_job.result()[n_base]
            covers += base
            caps += _name_capsules(base, self_only=True)  # last: self_only suffix
    gap = {}
    for cover in covers:  # the exact gap on the meshes (coal), not the fit's hull bound
        st = cf.cover_stats(cover, shapes, model, samples=20_000)
        gap[cover.group.link] = st.max_gap_m
        _log(f'{cover.group.name}: {len(cover.capsules)} capsule(s), largest gap from the '
             f'shapes {st.max_gap_m * 1e3:.1f} mm, {st.capsule_volume_m3 * 1e3:.1f} l')
    depth = _body_depths(model, shapes, caps)
    worst = min(depth.values())
    if worst < args.margin_m - 1e-9:
        raise FitCapsulesError(f'the fit covers a shape point only {worst * 1e3:.3f} mm deep '
                               f'(< margin {args.margin_m * 1e3:.1f} mm): a defect of the fit')
    _log(f'{len(caps)} capsules, {sum(c.capsule.volume_m3 for c in caps) * 1e3:.1f} l, '
         f'smallest vertex depth {worst * 1e3:.3f} mm ({time.monotonic() - t0:.0f} s)')
    pair_cfg = cf.SelfPairConfig(samples=args.samples, corner_samples=args.corner_samples,
                                 never_m=args.never_m, touch_m=args.touch_m, seed=args.seed)
    Q = cf.joint_samples(model, pair_cfg)
    shape_study = cf.study_self_pairs(model, shapes, Q, pair_cfg)
    _log(f'mesh pairs {shape_study.counts()} over {len(Q)} samples '
         f'({time.monotonic() - t0:.0f} s)')
    cap_study = cf.study_capsule_pairs(model, shapes, caps, shape_study, Q, pair_cfg)
    _log(f'capsule pairs {cap_study.counts()} ({time.monotonic() - t0:.0f} s)')
    _log_pairs(cap_study)
    if cap_study.uncovered:
        _log('mesh pairs within touch_m without a capsule pair (a body without capsules): '
             + ', '.join(f'{a}~{b}' for a, b in cap_study.uncovered))
    try:
        old = RobotModel(urdf, capsules=load_capsules(out)[0]).segments(pin.neutral(model))
        _log(f'replacing {len(old.radius)} capsules of ' + '%.1f l' % (1e3 * sum(
            cf.capsule_volume(r, float(np.linalg.norm(b - a)))
            for a, b, r in zip(old.a, old.b, old.radius))))
    except (OSError, ValueError):
        pass
    vol = sum(g.volume_m3 for g in groups)
    command = 'scripts/fit_capsules.py ' + ' '.join(shlex.quote(a) for a in args.argv)
    _write_yaml(out, command=command.strip(), margin_m=args.margin_m, pair_cfg=pair_cfg,
                n_samples=len(Q), caps=caps, depth=depth, gap=gap, shape_study=shape_study,
                cap_study=cap_study, shape_volume_m3=vol, objective=args.objective)
    _log(f'wrote {out} ({time.monotonic() - t0:.0f} s)')
    return 0


def check(args: argparse.Namespace) -> int:
    """Verify the capsule file against the URDF (module docstring); 0 if it holds."""
    urdf, path = Path(args.urdf), Path(args.out)
    shapes = load_robot_shape(urdf)
    model = pin.buildModelFromUrdf(str(urdf))
    with open(path, encoding='utf-8') as f:
        meta = (yaml.safe_load(f) or {}).get('fit') or {}
    try:
        margin = float(meta['margin_m'])
        never_m = float(meta['never_m'])
        touch_m = float(meta['touch_m'])
    except (KeyError, TypeError, ValueError) as exc:
        raise FitCapsulesError(f'{path}: no fit: margin_m / never_m / touch_m ({exc}); '
                               'was it written by this script?') from exc
    specs, pairs = load_capsules(path)
    problems = []
    caps = []
    for s in specs:
        for link in (s.link_a, s.link_b):
            if not model.existFrame(link):
                raise FitCapsulesError(f'{path}: capsule {s.name}: unknown link {link!r}')
        b = _in_frame(model, s.link_b, s.link_a, cf.Capsule(s.point_b, s.point_b, 0.0))[0]
        ja = model.frames[model.getFrameId(s.link_a)].parentJoint
        group_shapes = tuple(sh.name for sh, j in zip(shapes, body_joints(model, shapes))
                             if j == ja)
        caps.append(cf.NamedCapsule(s.name, s.link_a, cf.Capsule(s.point_a, b, s.radius_m),
                                    group_shapes, s.self_only))
        if s.self_only != (ja == 0):
            problems.append(f'capsule {s.name} on {s.link_a}: self_only is {s.self_only}, '
                            f'but the body is {"fixed" if ja == 0 else "moving"} (self_only '
                            'is for the fixed base)')
    flags = [c.self_only for c in caps]
    if True in flags and not all(flags[flags.index(True):]):
        problems.append('the self_only capsules do not all come last (the controller reads '
                        'them as a suffix)')
    moving, fixed = _groups(model, shapes)
    for g in moving + fixed:
        jg = model.frames[model.getFrameId(g.link)].parentJoint
        mine = [cf.Capsule(*_in_frame(model, nc.link, g.link, nc.capsule)) for nc in caps
                if model.frames[model.getFrameId(nc.link)].parentJoint == jg]
        if not mine:
            problems.append(f'{g.link}: no capsule on this body')
            continue
        d = cf.union_depth(g.points, mine)
        _log(f'{g.link}: {len(mine)} capsule(s), smallest vertex depth {d.min() * 1e3:.3f} mm')
        if d.min() < margin - 1e-9:
            problems.append(f'{g.link}: a shape vertex lies only {d.min() * 1e3:.3f} mm inside '
                            f'its capsules (margin {margin * 1e3:.1f} mm) at '
                            f'{np.round(g.points[int(np.argmin(d))], 4).tolist()}')
    cfg = cf.SelfPairConfig(samples=args.check_samples, corner_samples=max(
        1, args.check_samples // 320), refine_starts=0, never_m=never_m, touch_m=touch_m,
        seed=args.seed + 1)
    Q = cf.joint_samples(model, cfg)
    ss = cf.study_self_pairs(model, shapes, Q, cfg)
    listed_shapes = {frozenset(p) for p in (load_shape_self_pairs(path) or [])}
    for k, p in enumerate(ss.pairs):
        if ss.kind[k] == 'checked' and frozenset(p) not in listed_shapes:
            problems.append(f'mesh pair {p[0]}~{p[1]} comes within '
                            f'{ss.min_distance_m[k] * 1e3:.1f} mm (< never_m) and is not in '
                            'shape_self_pairs')
    cst = cf.study_capsule_pairs(model, shapes, caps, ss, Q, cfg)
    listed = {frozenset(p) for p in pairs}
    for k, p in enumerate(cst.study.pairs):
        rule = cst.rule[k]
        if rule.kind == 'checked' and frozenset(p) not in listed:
            problems.append(f'capsule pair {p[0]}~{p[1]}: its meshes come within '
                            f'{rule.mesh_min_m * 1e3:.1f} mm ({rule.governing[0]}~'
                            f'{rule.governing[1]}, < touch_m) and it is not in self_pairs')
        if frozenset(p) in listed and not rule.mesh_min_m <= never_m:
            problems.append(f'capsule pair {p[0]}~{p[1]} is a self pair, but its meshes stay '
                            f'{rule.mesh_min_m * 1e3:.1f} mm apart (> never_m) at every sample')
    joints = {nc.name: model.frames[model.getFrameId(nc.link)].parentJoint for nc in caps}
    for a, b in pairs:
        if adjacent_joints(model, joints[a], joints[b]):
            problems.append(f'self pair {a}~{b} is on adjacent bodies (always in contact)')
    _log(f'{len(Q)} samples: capsule pairs {cst.counts()}, mesh pairs {ss.counts()}')
    for p in problems:
        _log(f'FAIL: {p}')
    _log(f'{path}: ' + ('OK' if not problems else f'{len(problems)} problem(s)'))
    return 1 if problems else 0


def parser() -> argparse.ArgumentParser:
    """The command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--urdf', default=str(DEFAULT_URDF), help='robot URDF')
    ap.add_argument('--out', default=str(DEFAULT_OUT), help='capsule YAML to write / check')
    ap.add_argument('--margin-m', type=float, default=0.01,
                    help='depth of every shape point inside the capsules [m] (0.01)')
    ap.add_argument('--max-capsules', type=int, default=10,
                    help='capsules of the moving bodies at most (10)')
    ap.add_argument('--base-capsules', type=int, default=2,
                    help='self_only capsules of the fixed base (2)')
    ap.add_argument('--objective', choices=cf.OBJECTIVES, default='gap',
                    help="what each capsule and cut minimise: 'gap' (the largest distance "
                    "of a capsule point from its piece's hull) or 'volume' (gap)")
    ap.add_argument('--min-gain-l', type=float, default=2.0,
                    help='objective volume: split a capsule only if that saves this volume '
                    '[l] (2.0)')
    ap.add_argument('--min-gap-gain-mm', type=float, default=5.0,
                    help="objective gap: split a capsule only if that lowers its body's "
                    'largest gap by this [mm] per capsule added (5)')
    ap.add_argument('--samples', type=int, default=20_000,
                    help='uniform joint-space samples of the pair study (20000)')
    ap.add_argument('--corner-samples', type=int, default=150,
                    help='samples at each of the 32 limit corners of A2..A6 (150)')
    ap.add_argument('--never-m', type=float, default=0.1,
                    help='mesh pairs apart by more than this everywhere are not in '
                    'shape_self_pairs [m] (0.1)')
    ap.add_argument('--touch-m', type=float, default=0.01,
                    help='a capsule pair is a self pair iff a mesh pair of its bodies comes '
                    'within this [m] (0.01)')
    ap.add_argument('--seed', type=int, default=0, help='seed of the fit and the samples')
    ap.add_argument('--check', action='store_true',
                    help='verify the file instead of writing it (exit 1 if it fails)')
    ap.add_argument('--check-samples', type=int, default=4000,
                    help='uniform samples of --check (4000)')
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser().parse_args(argv)
    args.argv = argv
    if not (math.isfinite(args.margin_m) and args.margin_m >= 0.0):
        print(f'fit_capsules: --margin-m must be >= 0, got {args.margin_m}', file=sys.stderr)
        return 2
    try:
        return check(args) if args.check else fit(args)
    except (FitCapsulesError, cf.CapsuleFitError, ValueError, OSError) as exc:
        print(f'fit_capsules: {exc}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
