"""Implicit shapes (thesis 4.1) and the closed-form gradient of compositions (4.21-4.26)."""

from __future__ import annotations

from hypothesis import assume, example, given, settings, strategies as st
import numpy as np
import pytest

from cell.core.obstacles import (
    Box, Composite, Cylinder, Ellipsoid, HalfSpace, Sphere, Superellipsoid, contains,
    pose_matrix)
from cell.core.transforms import rpy_to_matrix
from follower_controller.core.shapes import (
    GenericBatch, ImplicitValue, QuadricBatch, SuperellipsoidBatch, beta, classify, compose,
    composition_weights, evaluate, evaluate_local, z1, z2)

PRIMITIVES = {
    'half_space': HalfSpace(),
    'sphere': Sphere(0.3),
    'ellipsoid': Ellipsoid((0.2, 0.35, 0.5)),
    'superellipsoid_boxy': Superellipsoid((0.2, 0.3, 0.4), 0.3, 0.5),
    'superellipsoid_round': Superellipsoid((0.3, 0.25, 0.2), 1.4, 1.1),
    'box': Box((0.3, 0.5, 0.7)),
    'cylinder': Cylinder(0.2, 0.6),
}
NESTED = Composite('union', (
    (Box((0.4, 0.2, 0.2)), pose_matrix([0.1, 0.0, 0.0], rpy_to_matrix([0.2, 0.0, 0.3]))),
    (Composite('intersection', (
        (Sphere(0.3), pose_matrix([0.2, 0.1, 0.0])),
        (Cylinder(0.2, 1.0), pose_matrix([0.0, 0.0, 0.1], rpy_to_matrix([0.5, 0.2, 0.1]))),
        (HalfSpace(), pose_matrix([0.0, 0.0, 0.15], rpy_to_matrix([0.3, -0.2, 0.0]))),
    )), pose_matrix([0.3, 0.1, 0.0], rpy_to_matrix([0.0, 0.5, 0.0]))),
    (Superellipsoid((0.1, 0.2, 0.15), 0.5, 0.8), pose_matrix([-0.2, 0.0, 0.1])),
))
SHAPES = dict(PRIMITIVES, nested=NESTED)

unit = st.floats(-1.0, 1.0)
angles = st.tuples(*[st.floats(-np.pi, np.pi)] * 3)
vec3 = st.tuples(unit, unit, unit)


def _fd_gradient(shape, pose, x, h):
    return np.array([(beta(shape, pose, x + h * e) - beta(shape, pose, x - h * e))[0] / (2 * h)
                     for e in np.eye(3)])


def _superellipsoid_plane_distance(shape, pose, x):
    """Smallest |local coordinate| of ``x`` over the superellipsoid leaves of ``shape``."""
    if isinstance(shape, Superellipsoid):
        return float(np.abs(pose[:3, :3].T @ (x - pose[:3, 3])).min())
    if isinstance(shape, Composite):
        return min(_superellipsoid_plane_distance(child, pose @ shape.child_pose(i), x)
                   for i, (child, _) in enumerate(shape.children))
    return np.inf


@pytest.mark.parametrize('name', sorted(SHAPES))
@settings(max_examples=60, deadline=None)
@given(origin=vec3, rpy=angles, offset=vec3)
@example(origin=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0), offset=(0.0, 1.0, 1e-11))
def test_gradient_equals_finite_differences(name, origin, rpy, offset):
    """Analytic grad Z (world frame) equals central differences away from kinks."""
    shape = SHAPES[name]
    pose = pose_matrix(np.array(origin) * 0.5, rpy_to_matrix(rpy))
    x = (pose[:3, 3] + np.array(offset) * 0.6)[None]
    v = evaluate(shape, pose, x)
    g1 = _fd_gradient(shape, pose, x, 1e-6)
    g2 = _fd_gradient(shape, pose, x, 1e-5)
    # a kink (Z1/Z2 switching branch, a gauge corner) within h shows as disagreement of the
    # two step sizes: that is a non-smooth point, excluded by the property
    assume(np.allclose(g1, g2, atol=1e-6, rtol=1e-6))
    # |x|^p with 1 < p < 2 (a superellipsoid gauge at one of its coordinate planes) has a merely
    # Hölder-continuous gradient: there a central difference is off by ~h^(p-1), far above the
    # tolerance, while both step sizes still agree. Such points are excluded geometrically.
    assume(_superellipsoid_plane_distance(shape, pose, x[0]) > 1e-4)
    np.testing.assert_allclose(v.gradient[0], g1, atol=2e-6, rtol=2e-6)


@settings(max_examples=200, deadline=None)
@given(a=st.floats(-10, 10).filter(lambda v: v == 0.0 or abs(v) > 1e-9),
       b=st.floats(-10, 10).filter(lambda v: v == 0.0 or abs(v) > 1e-9))
def test_sign_laws_of_z1_z2(a, b):
    """Z1 has the sign of the intersection (max), Z2 of the union (min) (4.5, 4.6).

    (Arguments below 1e-9 in magnitude are excluded: a + b + |a - b| cancels in floating point
    when |a| << |b|, a limit of the R-function form itself.)
    """
    a_, b_ = np.array([a]), np.array([b])
    assert z1(a_, b_)[0] == pytest.approx(2 * max(a, b), abs=1e-12)
    assert z2(a_, b_)[0] == pytest.approx(2 * min(a, b), abs=1e-12)
    assert np.sign(z1(a_, b_)[0]) == np.sign(max(a, b))
    assert np.sign(z2(a_, b_)[0]) == np.sign(min(a, b))
    # zero iff one argument is zero and the other is not positive (intersection) ...
    if a == 0.0 and b < 0.0:
        assert z1(a_, b_)[0] == 0.0
    if a == 0.0 and b > 0.0:
        assert z1(a_, b_)[0] > 0.0 and z2(a_, b_)[0] == 0.0


@settings(max_examples=100, deadline=None)
@given(betas=st.lists(st.floats(-3, 3), min_size=2, max_size=5),
       op=st.sampled_from(['intersection', 'union']))
def test_composition_weights_are_the_partials(betas, op):
    """P of (4.26) equals finite differences of the fold (4.4) w.r.t. each beta_i."""
    b = np.array(betas)[:, None]
    srt = np.sort(b[:, 0])
    assume(np.all(np.diff(srt) > 1e-3))  # away from ties (non-differentiable)
    z, p = composition_weights(op, b)
    for i in range(len(betas)):
        db = np.zeros_like(b)
        db[i] = 1e-6
        fd = (composition_weights(op, b + db)[0] - composition_weights(op, b - db)[0]) / 2e-6
        assert p[i, 0] == pytest.approx(fd[0], abs=1e-6)


def test_tie_gradient_is_the_mean():
    """At a == b the composed gradient is the mean of the one-sided gradients."""
    x = np.array([[0.5, 0.5, 0.0]])
    bx = ImplicitValue(np.abs(x[:, 0]) - 0.5, np.array([[1.0, 0.0, 0.0]]))
    by = ImplicitValue(np.abs(x[:, 1]) - 0.5, np.array([[0.0, 1.0, 0.0]]))
    v = compose('intersection', [bx, by])
    # one-sided gradients of Z1 = 2 max: (2, 0, 0) and (0, 2, 0)
    np.testing.assert_allclose(v.gradient[0], [1.0, 1.0, 0.0])


def _thesis_betas_cross(x, y):
    ax, ay = np.abs(x), np.abs(y)
    sx, sy = np.sign(x), np.sign(y)
    zero = np.zeros_like(x)

    def lin(v, gx, gy):
        return ImplicitValue(v, np.stack([gx, gy, zero], axis=1))

    b1 = lin(ax - 2.0, sx, zero)
    b2 = lin(ay - 0.5, zero, sy)
    b3 = lin(ax - 0.5, sx, zero)
    b4 = lin(ay - 2.0, zero, sy)
    circles = [lin((x - cx) ** 2 + (y - cy) ** 2 - 1.0, 2 * (x - cx), 2 * (y - cy))
               for cx, cy in ((2, 0), (-2, 0), (0, 2), (0, -2))]
    return b1, b2, b3, b4, circles


GRID = np.stack(np.meshgrid(np.linspace(-3.5, 3.5, 141), np.linspace(-3.5, 3.5, 141)),
                axis=-1).reshape(-1, 2)


def test_example_1_unit_box():
    """Thesis example 1: Z1(|x| - 1/2, |y| - 1/2) = |x| + |y| + ||x| - |y|| - 1."""
    x, y = GRID[:, 0], GRID[:, 1]
    zero = np.zeros_like(x)
    b1 = ImplicitValue(np.abs(x) - 0.5, np.stack([np.sign(x), zero, zero], axis=1))
    b2 = ImplicitValue(np.abs(y) - 0.5, np.stack([zero, np.sign(y), zero], axis=1))
    z = compose('intersection', [b1, b2]).value
    closed = np.abs(x) + np.abs(y) + np.abs(np.abs(x) - np.abs(y)) - 1.0
    np.testing.assert_allclose(z, closed, atol=1e-12)
    # classification (4.1): interior, boundary, exterior
    pts = np.array([[0.0, 0.0], [0.49, -0.2], [0.5, 0.1], [-0.3, -0.5], [0.5, 0.5],
                    [0.51, 0.0], [1.0, 1.0]])
    expect = [-1, -1, 0, 0, 0, 1, 1]
    z_pts = compose('intersection', [
        ImplicitValue(np.abs(pts[:, 0]) - 0.5, np.zeros((len(pts), 3))),
        ImplicitValue(np.abs(pts[:, 1]) - 0.5, np.zeros((len(pts), 3)))]).value
    got = np.where(np.abs(z_pts) < 1e-12, 0, np.sign(z_pts)).astype(int)
    assert got.tolist() == expect
    # our 3-D Box (quadratic slabs, 4.27-4.28 style) classifies the same in the plane z = 0
    pts3 = np.column_stack([pts, np.zeros(len(pts))])
    assert classify(Box((1.0, 1.0, 1.0)), np.eye(4), pts3, tol=1e-12).tolist() == expect


def test_strange_cross_4_7_and_closed_form_4_8():
    """Z2(Z1(b1, b2), Z1(b3, b4)) equals the closed form (4.8), and (4.7) classifies the cross.

    (4.8) as printed lost the outer absolute value: its four |.| terms cancel and leave
    2|x| + 2|y| - 5, which says (2.4, 0) is inside. The intended closed form is
    ``|u - 3/2| + |u + 3/2| - ||u - 3/2| - |u + 3/2|| + 2|x| + 2|y| - 5``, u = |x| - |y|.
    """
    x, y = GRID[:, 0], GRID[:, 1]
    b1, b2, b3, b4, circles = _thesis_betas_cross(x, y)
    cross = compose('union', [compose('intersection', [b1, b2]),
                              compose('intersection', [b3, b4])])
    u = np.abs(x) - np.abs(y)
    closed = (np.abs(u - 1.5) + np.abs(u + 1.5) - np.abs(np.abs(u - 1.5) - np.abs(u + 1.5))
              + 2 * np.abs(x) + 2 * np.abs(y) - 5.0)
    np.testing.assert_allclose(cross.value, closed, atol=1e-12)
    printed = 2 * np.abs(x) + 2 * np.abs(y) - 5.0
    assert not np.array_equal(np.sign(printed), np.sign(closed))
    # (4.7): the cross and the four unit circles
    z47 = compose('union', [compose('intersection', [b1, b2]),
                            compose('intersection', [b3, b4])] + circles).value
    inside_true = (((np.abs(x) <= 2) & (np.abs(y) <= 0.5))
                   | ((np.abs(x) <= 0.5) & (np.abs(y) <= 2)))
    for cx, cy in ((2, 0), (-2, 0), (0, 2), (0, -2)):
        inside_true |= (x - cx) ** 2 + (y - cy) ** 2 <= 1.0
    strict = np.abs(z47) > 1e-9
    assert np.array_equal((z47 < 0)[strict], inside_true[strict])
    # the same shape built from our 3-D primitives (boxes and cylinders, tall in z)
    children = [(Box((4.0, 1.0, 10.0)), np.eye(4)), (Box((1.0, 4.0, 10.0)), np.eye(4))]
    children += [(Cylinder(1.0, 10.0), pose_matrix([cx, cy, 0.0]))
                 for cx, cy in ((2, 0), (-2, 0), (0, 2), (0, -2))]
    shape = Composite('union', tuple(children))
    pts = np.column_stack([GRID, np.zeros(len(GRID))])
    z_prim = beta(shape, np.eye(4), pts)
    mask = strict & (np.abs(z_prim) > 1e-9)
    assert np.array_equal((z_prim < 0)[mask], (z47 < 0)[mask])


@pytest.mark.parametrize('name', sorted(SHAPES))
def test_sign_matches_membership(name):
    """beta < 0 exactly where the exact membership test says inside (4.1)."""
    shape = SHAPES[name]
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.8, 0.8, size=(4000, 3))
    z = evaluate_local(shape, x).value
    inside = contains(shape, x)
    far = np.abs(z) > 1e-9
    assert np.array_equal((z <= 0)[far], inside[far])


def test_batches_equal_per_shape_evaluation():
    """QuadricBatch / SuperellipsoidBatch / GenericBatch equal evaluate_local row by row."""
    rng = np.random.default_rng(4)
    quads = [PRIMITIVES[k] for k in ('sphere', 'ellipsoid', 'box', 'cylinder')] * 25
    supers = [PRIMITIVES['superellipsoid_boxy'], PRIMITIVES['superellipsoid_round']] * 20
    for batch, shapes in ((QuadricBatch(quads), quads), (SuperellipsoidBatch(supers), supers),
                          (GenericBatch([NESTED] * 10 + quads[:10]), [NESTED] * 10 + quads[:10])):
        x = rng.uniform(-0.7, 0.7, size=(len(shapes), 3))
        got = batch.evaluate(x)
        for i, shape in enumerate(shapes):
            ref = evaluate_local(shape, x[i:i + 1])
            assert got.value[i] == pytest.approx(ref.value[0], abs=1e-12)
            np.testing.assert_allclose(got.gradient[i], ref.gradient[0], atol=1e-12)
        sub = batch.take(np.array([3, 1]))
        np.testing.assert_allclose(sub.evaluate(x[[3, 1]]).value, got.value[[3, 1]])


def test_gradient_is_unit_on_the_boundary_of_quadrics():
    """beta is scaled to be a first-order signed distance at the boundary (|grad| ~ 1)."""
    for shape, point in ((Sphere(0.3), [0.3, 0.0, 0.0]), (Box((0.2, 0.4, 0.6)), [0.1, 0, 0]),
                         (Cylinder(0.2, 0.5), [0.0, 0.2, 0.0]),
                         (Cylinder(0.2, 0.5), [0.0, 0.0, 0.25])):
        v = evaluate_local(shape, np.array([point]))
        assert v.value[0] == pytest.approx(0.0, abs=1e-12)
        factor = 1.0 if isinstance(shape, Sphere) else 2.0  # Z1 = 2 max doubles it
        assert np.linalg.norm(v.gradient[0]) == pytest.approx(factor, rel=1e-9)
