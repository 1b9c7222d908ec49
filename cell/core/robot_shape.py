"""The robot's real shape: the `<collision>` geometry of its URDF, as coal geometry.

The KR 16-2's collision meshes (config/robots/kr16_2/, ROS-Industrial `kuka_kr16_support`)
are closed convex polyhedra, so a `coal.Convex` of each mesh *is* the mesh: GJK/EPA on it
gives exact signed distances (2-3 µs a pair, NOTES.md), where a triangle soup
(`coal.BVHModel`) would cost 34-700 µs and read an obstacle wholly inside it as outside.
`load_robot_shape` checks the convexity of every mesh it loads and refuses one that is not
convex (`RobotShapeError`, naming the file and by how much): a concave mesh would need a
convex decomposition, which this package does not make.

Primitives (`cylinder`, `box`, `sphere`, e.g. the camera tool) map to coal's own shapes.

Mesh URIs: ``package://leader_follower_cell/<path>`` resolves against the package's share
directory (the parent of `cell.core.cell_config.config_dir()`: the source tree or
``share/leader_follower_cell``); ``file://`` and plain paths resolve relative to the URDF.
Pure module (numpy, coal, xml; no ROS).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple, Sequence
from xml.etree import ElementTree

import coal
import numpy as np
import pinocchio as pin
import yaml

from cell.core.cell_config import config_dir
from cell.core.transforms import pose_from_xyz_rpy

PACKAGE = 'leader_follower_cell'
# A mesh vertex may lie this far outside a face plane and the mesh still count as convex [m]
# (STL stores float32: ~1e-7 m of rounding at 1 m).
CONVEXITY_TOLERANCE_M = 1e-6


class RobotShapeError(ValueError):
    """The robot's collision geometry cannot be read or is not what the monitor needs."""


class BodyShape(NamedTuple):
    """One collision element of a link.

    Attributes:
        link: the URDF link it is fixed on.
        name: unique name (the link, or ``link#k`` for a link's k-th element, k >= 1).
        geometry: coal geometry in its own frame (`coal.Convex` for a mesh).
        placement: 4x4 pose of that frame in the link frame.
        points: (n, 3) points whose convex hull is the shape, in the link frame [m]: a mesh's
            vertices; for a primitive, points sampled on its surface (at most 1 mm inside it,
            see `primitive_points`), for fitting covers and checking them.
        source: the mesh file, or the primitive and its dimensions.
    """

    link: str
    name: str
    geometry: coal.CollisionGeometry
    placement: np.ndarray
    points: np.ndarray
    source: str


def read_stl(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n, 3) [m] and triangles (t, 3) of an STL file (coal's MeshLoader)."""
    p = Path(path)
    if not p.is_file():
        raise RobotShapeError(f'mesh file {p} does not exist')
    try:
        bvh = coal.MeshLoader().load(str(p), np.ones(3))
    except Exception as exc:  # coal raises its own (unregistered) exception types
        raise RobotShapeError(f'cannot read mesh {p}: {exc}') from exc
    V = np.array(bvh.vertices(), dtype=float).reshape(-1, 3)  # (the whole array: one call)
    T = np.array([[bvh.tri_indices(i)[j] for j in range(3)] for i in range(bvh.num_tris)],
                 dtype=np.int64).reshape(-1, 3)
    if len(V) < 4 or len(T) < 4:
        raise RobotShapeError(f'mesh {p} has {len(V)} vertices and {len(T)} triangles: '
                              'not a closed solid')
    return V, T


def convexity_violation(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """Largest distance of a vertex outside the plane of a face (0 for a convex mesh) [m].

    Faces are oriented by their winding (counter-clockwise seen from outside, as STL
    specifies); a mesh wound the other way round reads as far from convex. Degenerate
    faces (area below 1e-14 m²) are skipped.
    """
    V = np.asarray(vertices, dtype=float)
    T = np.asarray(triangles, dtype=np.int64)
    n = np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]])
    norm = np.linalg.norm(n, axis=1)
    keep = norm > 2e-14
    n = n[keep] / norm[keep, None]
    offset = np.einsum('ij,ij->i', n, V[T[keep, 0]])
    return float(max(0.0, (V @ n.T - offset).max()))


def mesh_volume(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """Enclosed volume of a closed, outward-wound triangle mesh [m³] (divergence theorem)."""
    V = np.asarray(vertices, dtype=float)
    T = np.asarray(triangles, dtype=np.int64)
    return float(np.einsum('ij,ij->i', V[T[:, 0]], np.cross(V[T[:, 1]], V[T[:, 2]])).sum()
                 / 6.0)


def convex_geometry(vertices: np.ndarray, triangles: np.ndarray) -> coal.Convex:
    """coal.Convex of a closed convex triangle mesh."""
    pts = coal.StdVec_Vec3s()
    pts.extend([np.ascontiguousarray(v, dtype=float) for v in vertices])
    tris = coal.StdVec_Triangle()
    for t in np.asarray(triangles, dtype=np.int64).tolist():
        tris.append(coal.Triangle(int(t[0]), int(t[1]), int(t[2])))
    return coal.Convex(pts, tris)


def primitive_points(kind: str, size: tuple[float, ...], *, spacing_m: float = 0.005
                     ) -> np.ndarray:
    """Points on the surface of a primitive in its own frame, whose hull is within 1 mm of it.

    kind: 'cylinder' (radius, length; axis z, centred), 'box' (x, y, z sides) or 'sphere'
    (radius). Round surfaces are sampled with polygons circumscribed about them, so that
    the hull of the points *contains* the primitive (a cover fitted to the points covers
    the shape); the polygons' corners stand out by less than 1 mm.
    """
    if kind == 'box':
        hx, hy, hz = (0.5 * s for s in size)
        g = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1)
                      for sz in (-1, 1)])
        return g
    r = float(size[0])
    # a regular n-gon circumscribed about a circle of radius r: corners at r / cos(pi / n)
    n = max(8, int(math.ceil(math.pi / math.acos(r / (r + 1e-3)))))
    rc = r / math.cos(math.pi / n)
    if kind == 'cylinder':
        half = 0.5 * float(size[1])
        ang = 2.0 * math.pi * np.arange(n) / n
        ring = np.column_stack([rc * np.cos(ang), rc * np.sin(ang), np.zeros(n)])
        return np.vstack([ring + [0.0, 0.0, -half], ring + [0.0, 0.0, half]])
    if kind == 'sphere':
        # a cube-sphere grid scaled out to circumscribe: corners within 1 mm for r <= 0.3 m
        m = max(4, int(math.ceil(2 * r / spacing_m)))
        u = np.linspace(-1.0, 1.0, m)
        faces = []
        for axis in range(3):
            for sign in (-1.0, 1.0):
                a, b = np.meshgrid(u, u)
                p = np.zeros((a.size, 3))
                p[:, axis] = sign
                p[:, (axis + 1) % 3] = a.ravel()
                p[:, (axis + 2) % 3] = b.ravel()
                faces.append(p)
        P = np.vstack(faces)
        P /= np.linalg.norm(P, axis=1, keepdims=True)
        return P * (r / math.cos(math.pi / m))
    raise RobotShapeError(f'unknown primitive {kind!r}')


def _resolve_uri(uri: str, urdf: Path) -> Path:
    if uri.startswith('package://'):
        pkg, _, rest = uri[len('package://'):].partition('/')
        if pkg != PACKAGE:
            raise RobotShapeError(f'{urdf}: mesh {uri!r} is in package {pkg!r}; only '
                                  f'{PACKAGE!r} meshes resolve without a ROS install')
        # the package's share holds config/ (a colcon install, the source tree); the
        # config in use may sit elsewhere (LFC_CONFIG_DIR): config/... resolves under it
        head, _, tail = rest.partition('/')
        return config_dir() / tail if head == 'config' else config_dir().parent / rest
    if uri.startswith('file://'):
        uri = uri[len('file://'):]
    p = Path(uri)
    return p if p.is_absolute() else urdf.parent / p


def _floats(text: str | None, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in (text or '').split())
    except ValueError:
        vals = ()
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise RobotShapeError(f'{what} must be {n} finite numbers, got {text!r}')
    return vals


def _element_shape(link: str, name: str, elem: ElementTree.Element, urdf: Path) -> BodyShape:
    where = f'{urdf}: link {link} <collision>'
    origin = elem.find('origin')
    xyz = _floats(origin.get('xyz', '0 0 0') if origin is not None else '0 0 0', 3,
                  f'{where} origin xyz')
    rpy = _floats(origin.get('rpy', '0 0 0') if origin is not None else '0 0 0', 3,
                  f'{where} origin rpy')
    placement = pose_from_xyz_rpy(np.array(xyz), np.array(rpy))
    geo = elem.find('geometry')
    if geo is None or len(geo) != 1:
        raise RobotShapeError(f'{where} needs one <geometry> child')
    g = geo[0]
    if g.tag == 'mesh':
        path = _resolve_uri(g.get('filename', ''), urdf)
        scale = _floats(g.get('scale', '1 1 1'), 3, f'{where} mesh scale')
        V, T = read_stl(path)
        V = V * np.array(scale)
        off = convexity_violation(V, T)
        if off > CONVEXITY_TOLERANCE_M:
            raise RobotShapeError(
                f'{path}: not a convex mesh (a vertex lies {off * 1e3:.2f} mm outside a face '
                f'plane); the monitor measures exact distances on convex meshes only: give '
                f'link {link} a convex decomposition as several <collision> elements')
        geometry = convex_geometry(V, T)
        local = V
        source = str(path)
    elif g.tag == 'cylinder':
        r, length = (_floats(g.get('radius'), 1, f'{where} cylinder radius')[0],
                     _floats(g.get('length'), 1, f'{where} cylinder length')[0])
        if not (r > 0 and length > 0):
            raise RobotShapeError(f'{where}: cylinder radius and length must be > 0')
        geometry = coal.Cylinder(r, length)
        local = primitive_points('cylinder', (r, length))
        source = f'cylinder r={r} length={length}'
    elif g.tag == 'box':
        size = _floats(g.get('size'), 3, f'{where} box size')
        if not min(size) > 0:
            raise RobotShapeError(f'{where}: box sides must be > 0')
        geometry = coal.Box(*size)
        local = primitive_points('box', size)
        source = f'box {size}'
    elif g.tag == 'sphere':
        r = _floats(g.get('radius'), 1, f'{where} sphere radius')[0]
        if not r > 0:
            raise RobotShapeError(f'{where}: sphere radius must be > 0')
        geometry = coal.Sphere(r)
        local = primitive_points('sphere', (r,))
        source = f'sphere r={r}'
    else:
        raise RobotShapeError(f'{where}: unsupported geometry <{g.tag}>')
    points = local @ placement[:3, :3].T + placement[:3, 3]
    return BodyShape(link, name, geometry, placement, points, source)


def load_robot_shape(urdf_path: str | Path) -> tuple[BodyShape, ...]:
    """Every `<collision>` element of a URDF as a BodyShape, in document order.

    Raises:
        RobotShapeError: the URDF cannot be parsed, a mesh is missing or not convex, or a
            geometry is malformed (the message names the file and link).
    """
    urdf = Path(urdf_path)
    try:
        root = ElementTree.parse(urdf).getroot()
    except (OSError, ElementTree.ParseError) as exc:
        raise RobotShapeError(f'cannot read URDF {urdf}: {exc}') from exc
    out: list[BodyShape] = []
    for link in root.findall('link'):
        lname = link.get('name', '')
        for k, elem in enumerate(link.findall('collision')):
            name = lname if k == 0 else f'{lname}#{k}'
            out.append(_element_shape(lname, name, elem, urdf))
    return tuple(out)


def body_joints(model: pin.Model, shapes: Sequence[BodyShape]) -> list[int]:
    """The Pinocchio joint each shape moves with (its link's parent joint; 0: the base)."""
    out = []
    for s in shapes:
        if not model.existFrame(s.link):
            raise RobotShapeError(f'shape {s.name}: the model has no link {s.link!r}')
        out.append(int(model.frames[model.getFrameId(s.link)].parentJoint))
    return out


def adjacent_joints(model: pin.Model, j1: int, j2: int) -> bool:
    """True if two bodies (by joint id) are one rigid body or joined by one joint.

    Links merged over fixed joints (link_6, flange, camera_tool) are one body; a link and
    its parent or child link touch at their joint, as MoveIt's "Adjacent" pairs.
    """
    return j1 == j2 or int(model.parents[j1]) == j2 or int(model.parents[j2]) == j1


def non_adjacent_pairs(model: pin.Model,
                       shapes: Sequence[BodyShape]) -> list[tuple[str, str]]:
    """Every pair of shapes on bodies that are neither the same nor adjacent (by name)."""
    joints = body_joints(model, shapes)
    n = len(shapes)
    return [(shapes[i].name, shapes[j].name) for i in range(n) for j in range(i + 1, n)
            if not adjacent_joints(model, joints[i], joints[j])]


def load_shape_self_pairs(path: str | Path) -> list[tuple[str, str]] | None:
    """The shape pairs the ground-truth monitor checks for self collision, or None.

    Read from the key ``shape_self_pairs`` of a capsule file (config/robots/
    kr16_capsules.yaml, written by scripts/fit_capsules.py from sampling the joint space):
    pairs of `BodyShape.name`s. None when the file has no such key (then check every
    `non_adjacent_pairs`).
    """
    try:
        with open(path, encoding='utf-8') as f:
            d = yaml.safe_load(f) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise RobotShapeError(f'cannot read {path}: {exc}') from exc
    pairs = d.get('shape_self_pairs')
    if pairs is None:
        return None
    out = []
    for i, p in enumerate(pairs):
        if not isinstance(p, (list, tuple)) or len(p) != 2:
            raise RobotShapeError(f'{path}: shape_self_pairs[{i}] = {p!r} is not a pair')
        out.append((str(p[0]), str(p[1])))
    return out
