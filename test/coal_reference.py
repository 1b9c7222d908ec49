"""coal through one ``pin.GeometryModel``: the oracle of the compiled coal backend.

``CoalDistance`` (``follower_controller.core.coal_distance``) runs every tick in C++
(``_coal_pairs``). This is the same computation from Python on Pinocchio's geometry layer:
one ``pin.computeDistances`` call over the active pairs, results read through coal's
bindings, the axis witnesses and the min over parts in numpy (``test_coal_pairs.py``
compares the two). Only the tests run it.
"""

from __future__ import annotations

import math
import operator
from typing import NamedTuple, Sequence

import coal
import numpy as np
import pinocchio as pin

from cell.core import coal_geometry
from cell.core.obstacles import Composite, Shape, Superellipsoid
from follower_controller.core.coal_distance import _rotation_z_to_rows
from follower_controller.core.distance import (
    _near_empty, DistanceConfig, DistanceInputError, NearPairs, PairDistances,
    PosedObstacle)
from follower_controller.core.distance_packing import check_segments, empty_pairs
from follower_controller.core.distance_types import _range_message
from sd_reference import (
    _closest_on_segment, _defaults, _einsum, _halfspace_rows, _part_geometry,
    _point_velocity, _reduce, RefLayout)

_clip = np.clip
_GET_D = operator.attrgetter('min_distance')
# rough per-tick costs deciding whether near() runs the numpy broad phase or evaluates
# every pair [us]
_BROAD_PHASE_US = 20.0
_PAIR_PRIMITIVE_US = 0.4
_PAIR_MESH_US = 1.5


class _Binding(NamedTuple):
    """Capsules fixed on the joints of a Pinocchio model (see CoalDistance.bind_robot)."""

    model: pin.Model
    data: pin.Data
    joints: tuple[int, ...]
    placements: tuple[pin.SE3, ...]
    radius: np.ndarray
    length: np.ndarray


class _CoalScene:
    """One ``pin.GeometryModel`` of a layout: the capsules and the bounded convex parts.

    Capsule s is geometry s (on its joint when bound, else on the universe with a placement
    written per tick); bounded part j (layout part ``bnd[j]``) is geometry S + j and
    half-space part h (``half[h]``) geometry S + B + h, on the universe joint, placed only
    when their obstacle's pose changed; collision pair p = s * B + j for the bounded parts,
    S * B + s * H + h for the half-spaces (used by ``near``; ``update`` keeps the numpy
    closed form). One ``pin.computeDistances`` call runs GJK/EPA over the active pairs in C++
    and clears each result (no stale negative distance); the results are read through
    cached proxies.
    """

    def __init__(self, layout: RefLayout, binding: _Binding | None) -> None:
        n_seg = layout.n_seg
        self.bnd = np.flatnonzero(layout.bounded)
        self.half = np.flatnonzero(~layout.bounded)
        n_b = len(self.bnd)
        gm = pin.GeometryModel()
        self.capsules: list[coal.Capsule] = []
        for s in range(n_seg):
            if binding is None:
                geom = coal.Capsule(0.1, 1.0)
                jid, pl = 0, pin.SE3.Identity()
            else:
                geom = coal.Capsule(float(binding.radius[s]), float(binding.length[s]))
                jid, pl = binding.joints[s], binding.placements[s]
            self.capsules.append(geom)
            gm.addGeometryObject(pin.GeometryObject(f'capsule_{s}', jid, pl, geom))
        n_h = len(self.half)
        for k in self.bnd.tolist() + self.half.tolist():
            gm.addGeometryObject(pin.GeometryObject(
                f'part_{k}', 0, pin.SE3.Identity(), coal_geometry.to_coal(layout.parts[k].shape)))
        for s in range(n_seg):
            for j in range(n_b):
                gm.addCollisionPair(pin.CollisionPair(s, n_seg + j))
        for s in range(n_seg):
            for h in range(n_h):
                gm.addCollisionPair(pin.CollisionPair(s, n_seg + n_b + h))
        gd = pin.GeometryData(gm)
        for req in gd.distanceRequests:
            req.enable_signed_distance = True
        self.gm, self.gd = gm, gd
        self.results = list(gd.distanceResults)  # proxies, updated in place
        self.objects = list(gm.geometryObjects)
        if binding is None:
            self.model = pin.Model()
            self.data = self.model.createData()
        else:
            self.model, self.data = binding.model, binding.data
        self.bound = binding is not None
        # 1 / |b - a|^2 of the capsule axes: constant for bound capsules
        self.inv_l2 = None if binding is None else _inv_l2(binding.length)
        n_g = n_seg + n_b + n_h
        self.first = np.repeat(np.arange(n_seg), n_b).reshape(n_seg, n_b)
        self.second = n_seg + np.tile(np.arange(n_b), n_seg).reshape(n_seg, n_b)
        self.first_h = np.repeat(np.arange(n_seg), n_h)
        self.second_h = n_seg + n_b + np.tile(np.arange(n_h), n_seg)
        self.map = np.zeros((n_g, n_g), dtype=bool)
        self.map_all = self.map.copy()
        self.map_all[self.first, self.second] = True
        self.map_all[self.first_h, self.second_h] = True
        self.map_bounded = self.map_all.copy()
        self.map_bounded[self.first_h, self.second_h] = False
        self.active: object = 'all'
        self.n_seg, self.n_bnd, self.n_half = n_seg, n_b, n_h
        self.results_half = self.results[n_seg * n_b:]
        self.b_obs = layout.part_obs[self.bnd]
        self.b_radius = layout.radius[self.bnd]
        self.h_obs = layout.part_obs[self.half]
        self.b_obs_l = self.b_obs.tolist()
        self.h_obs_l = self.h_obs.tolist()
        parts = layout.parts
        # per obstacle: (bounded index j or half index h, local pose or None, centre offset)
        self.obs_b: list[list[tuple[int, np.ndarray | None, np.ndarray | None]]] = [
            [] for _ in range(layout.n_obs)]
        for j, k in enumerate(self.bnd.tolist()):
            c = layout.centre_local[k]
            self.obs_b[parts[k].obs_index].append(
                (j, parts[k].local_pose, c if np.any(c != 0.0) else None))
        self.obs_h: list[list[tuple[int, np.ndarray | None]]] = [[] for _ in range(layout.n_obs)]
        for h, k in enumerate(self.half.tolist()):
            self.obs_h[parts[k].obs_index].append((h, parts[k].local_pose))
        self.centre = np.zeros((n_b, 3))
        self.poses: np.ndarray | None = None
        self.last_segments: list | None = None  # (a, b, r) per capsule at the last placement
        self.se3 = pin.SE3.Identity()
        # layout row (s * K + part) of each coal pair
        self.row_of_pair = (self.first * layout.n_parts + self.bnd[None, :]).reshape(-1)
        self.simple = layout.simple
        self.n_obs = layout.n_obs
        # evaluating every pair in C++ (and reading it) vs the numpy broad phase
        cost = sum(_PAIR_MESH_US if isinstance(parts[k].shape, (Superellipsoid, Composite))
                   else _PAIR_PRIMITIVE_US for k in self.bnd.tolist())
        self.broad_phase = n_seg * cost > _BROAD_PHASE_US
        # obstacle of every pair (bounded pairs, then half-space pairs)
        self.n_bp = n_seg * n_b
        self.obs_of_pair = np.concatenate((np.tile(self.b_obs, n_seg),
                                           np.tile(self.h_obs, n_seg))).astype(int)
        self.rho_all = np.zeros(0)  # range of every pair [m] (set by ranges)

    def ranges(self, range_m: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """(range per bounded pair (S*B,), per half-space pair (S*H,), any finite) [m]."""
        rng = np.asarray(range_m, dtype=float)
        if rng.ndim == 0:
            rng = np.full(self.n_obs, float(rng))
        if rng.shape != (self.n_obs,) or math.isnan(float(rng.sum())):
            raise DistanceInputError(_range_message(self.n_obs, range_m))
        rho_all = rng[self.obs_of_pair]
        self.rho_all = rho_all
        return rho_all[:self.n_bp], rho_all[self.n_bp:], bool(float(rng.min()) < math.inf)

    def place_obstacles(self, poses: np.ndarray) -> None:
        """Write the placements of the parts whose obstacle moved since the last call."""
        if self.poses is None:
            changed: Sequence[int] = range(len(poses))
        else:
            ch = (poses != self.poses).reshape(len(poses), 16).any(axis=1)
            if not ch.any():
                return
            changed = np.flatnonzero(ch).tolist()
        self.poses = poses
        se3, objs, n_seg = self.se3, self.objects, self.n_seg
        for oi in changed:
            P = poses[oi]
            for j, local, c in self.obs_b[oi]:
                T = P if local is None else P @ local
                se3.rotation = T[:3, :3]
                se3.translation = T[:3, 3]
                objs[n_seg + j].placement = se3
                if self.broad_phase:
                    self.centre[j] = T[:3, 3] if c is None else T[:3, :3] @ c + T[:3, 3]
            for h, local in self.obs_h[oi]:
                T = P if local is None else P @ local
                se3.rotation = T[:3, :3]
                se3.translation = T[:3, 3]
                objs[n_seg + self.n_bnd + h].placement = se3

    def place_capsules(self, a: np.ndarray, b: np.ndarray, r: np.ndarray) -> None:
        """Placements (and radius, length) of unbound capsules from the world segments."""
        al, bl, rl = a.tolist(), b.tolist(), r.tolist()
        se3, objs, caps = self.se3, self.objects, self.capsules
        last = self.last_segments
        for s in range(self.n_seg):
            a_s, b_s, r_s = al[s], bl[s], rl[s]
            if last is not None and last[s] == (a_s, b_s, r_s):
                continue
            d0, d1, d2 = b_s[0] - a_s[0], b_s[1] - a_s[1], b_s[2] - a_s[2]
            length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            cap = caps[s]
            cap.radius = r_s
            cap.halfLength = 0.5 * length
            se3.rotation = np.array(_rotation_z_to_rows(d0, d1, d2, length))
            se3.translation = np.array([0.5 * (a_s[0] + b_s[0]), 0.5 * (a_s[1] + b_s[1]),
                                        0.5 * (a_s[2] + b_s[2])])
            objs[s].placement = se3
        self.last_segments = list(zip(al, bl, rl))

    def compute(self, active: np.ndarray | None, half: bool) -> None:
        """Run GJK/EPA over the active pairs in one C++ call.

        Args:
            active: (S, B) mask of the bounded-part pairs; None: all of them.
            half: also the half-space pairs.
        """
        if active is None:
            key: object = 'all' if half else 'bounded'
            if key != self.active:
                self.gd.setActiveCollisionPairs(
                    self.gm, self.map_all if half else self.map_bounded, True)
                self.active = key
        else:
            self.map[self.first, self.second] = active
            self.map[self.first_h, self.second_h] = half
            self.gd.setActiveCollisionPairs(self.gm, self.map, True)
            self.active = None
        pin.computeDistances(self.gm, self.gd)


class PinCoalDistance:
    """The coal backend on one ``pin.GeometryModel``: update, near, bind_robot."""

    def __init__(self, config: DistanceConfig | None = None) -> None:
        self.config = config or DistanceConfig(distance_backend='coal')
        self._layout: RefLayout | None = None
        self._scene: _CoalScene | None = None
        self._binding: _Binding | None = None
        self._ids: list[int] = []
        self._shapes: list[Shape] = []

    def reset(self) -> None:
        """Drop cached geometry."""
        self._layout = None
        self._scene = None

    def bind_robot(self, model, data, joints, placements, radius, length) -> None:
        """Capsule s on joint ``joints[s]``: Pinocchio places it from ``data.oMi``."""
        self._binding = _Binding(model, data, tuple(int(j) for j in joints), tuple(placements),
                                 np.asarray(radius, dtype=float).copy(),
                                 np.asarray(length, dtype=float).copy())
        self.reset()

    def update(self, seg_a, seg_b, radius, obstacles, *, rho_max_m=None) -> PairDistances:
        rho = self.config.rho_max_m if rho_max_m is None else rho_max_m
        return self._ref_update(seg_a, seg_b, radius, obstacles, rho)

    def near(self, seg_a, seg_b, radius, obstacles, range_m, *, velocities=True) -> NearPairs:
        return self._ref_near(seg_a, seg_b, radius, obstacles, range_m, velocities=velocities)

    def _prepare(self, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                 obstacles: Sequence[PosedObstacle]) -> tuple[RefLayout, _CoalScene, np.ndarray]:
        """Layout and scene for these obstacles, with every placement current."""
        n_seg = a.shape[0]
        layout, scene = self._layout, self._scene
        ids = [o.id for o in obstacles]
        shapes = [o.shape for o in obstacles]
        if (layout is None or scene is None or layout.n_seg != n_seg or ids != self._ids
                or any(x is not y and x != y for x, y in zip(shapes, self._shapes))):
            binding = self._binding
            if binding is not None and len(binding.joints) != n_seg:
                raise DistanceInputError(f'{n_seg} segments, but {len(binding.joints)} '
                                         'capsules are bound')
            layout = RefLayout(n_seg, obstacles)
            scene = _CoalScene(layout, binding)
            self._layout, self._scene = layout, scene
            self._ids = ids
        self._shapes = shapes  # equal shapes: keep the new objects (identity next time)
        poses = np.array([o.pose for o in obstacles], dtype=float)
        if poses.shape != (len(obstacles), 4, 4) or not math.isfinite(float(poses.sum())):
            raise DistanceInputError('obstacle poses must be finite 4x4 matrices')
        scene.place_obstacles(poses)
        if not scene.bound:
            scene.place_capsules(a, b, r)
        pin.updateGeometryPlacements(scene.model, scene.data, scene.gm, scene.gd)
        return layout, scene, poses

    def _ref_update(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                    obstacles: Sequence[PosedObstacle], rho: float | np.ndarray
                    ) -> PairDistances:
        """The reference of `update`: pin.computeDistances, results read through coal."""
        a, b, r = check_segments(seg_a, seg_b, radius)
        if not obstacles:
            return empty_pairs(a.shape[0], 0)
        layout, scene, poses = self._prepare(a, b, r, obstacles)
        geo = _part_geometry(layout, obstacles, poses)
        d_axis, p_rob, p_obs, normal, evaluated = _defaults(layout, geo, a, b, r, rho)
        n_rows = len(d_axis)
        all_rows = evaluated is None
        if all_rows:
            evaluated = np.ones(n_rows, dtype=bool)
        pen = np.zeros(n_rows, dtype=bool)
        hrows = layout.groups.get('half')
        if hrows is not None:
            dh, pr, po, nh = _halfspace_rows(hrows, layout, geo, a, b)
            d_axis[hrows], p_rob[hrows], p_obs[hrows], normal[hrows] = dh, pr, po, nh
            evaluated[hrows] = True
            pen[hrows] = dh < 0.0
        if scene.n_bnd:
            act = None if all_rows else evaluated[scene.row_of_pair]
            pairs = (range(len(scene.row_of_pair)) if act is None
                     else np.flatnonzero(act).tolist())
            if len(pairs):
                scene.compute(None if act is None else act.reshape(scene.n_seg, scene.n_bnd),
                              False)
                self._exact_rows(scene, pairs, a, b, r, d_axis, p_rob, p_obs, normal, pen)
        dist = d_axis - r[layout.row_seg]
        conv = evaluated.copy()
        dist, (p_rob, p_obs, normal, conv, evaluated, pen) = _reduce(
            layout, dist, (p_rob, p_obs, normal, conv, evaluated, pen))
        vel = _point_velocity(obstacles, layout.out_obs, p_obs)
        return PairDistances(dist, p_rob, p_obs, normal, layout.out_seg, layout.out_obs,
                             conv, evaluated, pen, vel)

    @staticmethod
    def _exact_rows(scene: _CoalScene, pairs: Sequence[int], a: np.ndarray, b: np.ndarray,
                    r: np.ndarray, d_axis: np.ndarray, p_rob: np.ndarray, p_obs: np.ndarray,
                    normal: np.ndarray, pen: np.ndarray) -> None:
        """Fill the layout rows of evaluated coal pairs (vectorized over the pairs)."""
        res = scene.results
        sel = [res[p] for p in pairs]
        d_rows = np.fromiter(map(_GET_D, sel), float, len(sel))
        p2 = np.array([x.getNearestPoint2() for x in sel]).reshape(-1, 3)
        idx = np.asarray(pairs, dtype=int)
        rows = scene.row_of_pair[idx]
        seg = idx // max(scene.n_bnd, 1)
        rr = r[seg]
        dvec = b - a
        inv_l2 = _inv_l2(np.sqrt(_einsum('ij,ij->i', dvec, dvec)))
        ax_pt, n_ours, d_rows = _axis_witness(sel, list(range(len(sel))), d_rows, p2, a[seg],
                                              dvec[seg], inv_l2[seg], rr)
        d_axis[rows] = d_rows + rr
        p_rob[rows] = ax_pt
        p_obs[rows] = p2
        normal[rows] = n_ours
        pen[rows] = d_rows + rr < 0.0

    def _ref_near(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                  obstacles: Sequence[PosedObstacle], range_m: float | np.ndarray, *,
                  velocities: bool = True) -> NearPairs:
        """The reference of `near`.

        It evaluates every pair where that is cheaper than the numpy broad phase (few pairs of
        primitives), and the half-spaces in coal too.
        """
        binding = self._binding
        if (binding is not None and type(seg_a) is np.ndarray and type(seg_b) is np.ndarray
                and seg_a.shape == seg_b.shape == (len(binding.joints), 3)
                and seg_a.dtype == seg_b.dtype == np.float64):
            # bound capsules: radii and lengths are the bound ones; only the axes are checked
            a, b, r = seg_a, seg_b, binding.radius
            if not math.isfinite(float(a.sum() + b.sum())):
                raise DistanceInputError('segments and radii must be finite')
        else:
            a, b, r = check_segments(seg_a, seg_b, radius)
        if not obstacles:
            return _near_empty(math.inf)
        layout, scene, _ = self._prepare(a, b, r, obstacles)
        rho_pair, rho_half, finite = scene.ranges(range_m)
        min_d = math.inf
        n_b, n_h, n_seg = scene.n_bnd, scene.n_half, scene.n_seg
        n_bp = n_seg * n_b  # bounded pairs come first, then the half-space pairs
        dvec = inv_l2 = None
        pairs = None
        if n_b and scene.broad_phase and finite:
            dvec = b - a
            inv_l2 = scene.inv_l2
            if inv_l2 is None:
                inv_l2 = _inv_l2(np.sqrt(_einsum('ij,ij->i', dvec, dvec)))
            w = scene.centre[None, :, :] - a[:, None, :]  # (S, B, 3)
            t = _clip(_einsum('sbj,sj->sb', w, dvec) * inv_l2[:, None], 0.0, 1.0)
            diff = w - t[..., None] * dvec[:, None, :]
            bound = (np.sqrt(_einsum('sbj,sbj->sb', diff, diff)) - scene.b_radius[None, :]
                     - r[:, None])
            act = bound <= rho_pair.reshape(bound.shape)
            pairs = np.flatnonzero(act)
            if pairs.size < act.size:
                min_d = float(bound[~act].min())
            scene.compute(act, True)
            res = scene.results
            sel: Sequence = [res[p] for p in pairs.tolist()] + scene.results_half
            rho_sel = np.concatenate((rho_pair[pairs], rho_half))
            pairs = np.concatenate((pairs, np.arange(n_bp, n_bp + n_seg * n_h)))
        else:
            scene.compute(None, True)
            sel = scene.results
            rho_sel = scene.rho_all
        coal_hits: list[tuple[int, float, int]] = []  # (pair, d, index into sel)
        if sel:
            d = np.fromiter(map(_GET_D, sel), float, len(sel))
            min_d = min(min_d, float(d.min()))
            hit = np.flatnonzero(d <= rho_sel)
            if hit.size:
                hl = hit.tolist()
                pl = hl if pairs is None else pairs[hit].tolist()
                coal_hits = list(zip(pl, d[hit].tolist(), hl))
        if not coal_hits:
            return _near_empty(min_d)
        # few pairs: witness points on Python floats
        al, rl = a.tolist(), r.tolist()
        rows: list[tuple] = []  # (d, seg, obs, p_rob, p_obs, normal)
        if dvec is None:
            dvec = b - a
            inv_l2 = scene.inv_l2
            if inv_l2 is None:
                inv_l2 = _inv_l2(np.sqrt(_einsum('ij,ij->i', dvec, dvec)))
        dl, il = dvec.tolist(), inv_l2.tolist()  # type: ignore[union-attr]
        b_obs, h_obs = scene.b_obs_l, scene.h_obs_l
        for p, d, i in coal_hits:
            if p < n_bp:
                s, j = divmod(p, n_b)
                o = b_obs[j]
            else:
                s, h = divmod(p - n_bp, n_h)
                o = h_obs[h]
            x = sel[i]
            q2 = x.getNearestPoint2().tolist()
            rs = rl[s]
            if d < 1e-6 - rs:
                # the axis is (nearly) in contact: coal's p1 and normal; p2 - p1 = d n_c,
                # n_c from the capsule to the obstacle, axis point = p1 - r n_c
                nc = x.normal.tolist()
                q1 = x.getNearestPoint1().tolist()
                n = [-nc[0], -nc[1], -nc[2]]
                pr = [q1[0] + rs * n[0], q1[1] + rs * n[1], q1[2] + rs * n[2]]
            else:
                # the capsule's nearest point to p2 lies on the line from its axis point (the
                # segment point closest to p2) to p2
                a_s, d_s = al[s], dl[s]
                u = ((q2[0] - a_s[0]) * d_s[0] + (q2[1] - a_s[1]) * d_s[1]
                     + (q2[2] - a_s[2]) * d_s[2]) * il[s]
                u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
                pr = [a_s[0] + u * d_s[0], a_s[1] + u * d_s[1], a_s[2] + u * d_s[2]]
                v0, v1, v2 = pr[0] - q2[0], pr[1] - q2[1], pr[2] - q2[2]
                vn = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
                k = 1.0 / max(vn, 1e-300)
                n = [v0 * k, v1 * k, v2 * k]
                if 0.0 < vn - rs < d:  # as _axis_witness
                    d = vn - rs
                    min_d = min(min_d, d)
            rows.append((d, s, o, pr, q2, n))
        if not scene.simple and len(rows) > 1:  # composites: the nearest part of each pair
            best: dict[tuple[int, int], tuple] = {}
            for row in rows:
                key = (row[1], row[2])
                if key not in best or row[0] < best[key][0]:
                    best[key] = row
            rows = list(best.values())
        if velocities:
            cache: dict[int, tuple] = {}
            flat = [(d, s, o, *pr, *po, *n, *_point_velocity_f(obstacles, o, po, cache))
                    for d, s, o, pr, po, n in rows]
        else:
            flat = [(d, s, o, *pr, *po, *n, 0.0, 0.0, 0.0) for d, s, o, pr, po, n in rows]
        m = np.array(flat)  # one array, column views: (K, 15)
        return NearPairs(m[:, 0], m[:, 3:6], m[:, 6:9], m[:, 9:12], m[:, 1].astype(int),
                         m[:, 2].astype(int), m[:, 12:15], min_d)


def _point_velocity_f(obstacles: Sequence[PosedObstacle], o: int, p: Sequence[float],
                      cache: dict[int, tuple]) -> tuple[float, float, float]:
    """Velocity v + w x (p - origin) of obstacle o's material point at p, floats [m/s]."""
    c = cache.get(o)
    if c is None:
        ob = obstacles[o]
        v, w = ob.linear_velocity, ob.angular_velocity
        c = (None if v is None else np.asarray(v, dtype=float).tolist(),
             None if w is None else np.asarray(w, dtype=float).tolist(),
             None if w is None else ob.pose[:3, 3].tolist())
        cache[o] = c
    v, w, org = c
    vx, vy, vz = (0.0, 0.0, 0.0) if v is None else v
    if w is not None:
        r0, r1, r2 = p[0] - org[0], p[1] - org[1], p[2] - org[2]
        vx += w[1] * r2 - w[2] * r1
        vy += w[2] * r0 - w[0] * r2
        vz += w[0] * r1 - w[1] * r0
    return vx, vy, vz


def _axis_witness(sel: Sequence, hits: list[int], d: np.ndarray, p2: np.ndarray, a: np.ndarray,
                  dvec: np.ndarray, inv_l2: np.ndarray, r: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis witness point, normal (to the robot) and distance of coal pairs.

    The capsule's nearest point to p2 lies on the line from its axis point to p2, so the
    axis point is the segment point closest to p2; where the axis itself is (nearly) in
    contact coal's p1 and normal are used: p2 - p1 = d n_coal (n_coal from the capsule to
    the obstacle), axis point = p1 + r n_ours with n_ours = -n_coal. For separated pairs the
    distance is ``min(d, |axis point - p2| - r)``: p2 is a point of the obstacle, so that is
    an upper bound of the true distance too, and tighter where GJK stopped early (on the
    10^4-vertex intersection meshes by up to 0.7 mm, measured in test_coal_pairs.py).
    """
    ax = _closest_on_segment(p2, a, dvec, inv_l2)
    v = ax - p2
    vn = np.sqrt(_einsum('ij,ij->i', v, v))
    nrm = v / np.maximum(vn, 1e-300)[:, None]
    tight = vn - r
    d = np.where((d > 0.0) & (tight > 0.0) & (tight < d), tight, d)
    close = np.flatnonzero(d < 1e-6 - r)
    if close.size:
        cl = close.tolist()
        n_c = -np.array([sel[hits[i]].normal for i in cl]).reshape(-1, 3)
        nrm[close] = n_c
        ax[close] = (np.array([sel[hits[i]].getNearestPoint1() for i in cl]).reshape(-1, 3)
                     + r[close, None] * n_c)
    return ax, nrm, d


def _inv_l2(length: np.ndarray) -> np.ndarray:
    l2 = length * length
    ok = l2 > 1e-18
    return np.where(ok, 1.0 / np.where(ok, l2, 1.0), 0.0)
