"""Projection on obstacle tangent planes and the feed-forward γ (thesis 6.2-6.10, 6.85)."""

from __future__ import annotations

import math

from hypothesis import assume, given, settings, strategies as st
import numpy as np

import projection_reference as pj

vec = st.lists(st.floats(-10.0, 10.0), min_size=3, max_size=3).map(np.array)
KP, KD = 400.0, 30.0


def unit(v):
    return v / np.linalg.norm(v)


# -- S(n) and R(n) ----------------------------------------------------------------------------


@given(vec)
def test_tangent_projector_laws(n):
    """S(n) is symmetric, idempotent, S(n) n = 0 (6.11, 6.15), scale-invariant."""
    assume(np.linalg.norm(n) > 1e-3)
    S = pj.tangent_projector(n)
    np.testing.assert_allclose(S, S.T, atol=1e-12)
    np.testing.assert_allclose(S @ S, S, atol=1e-12)
    np.testing.assert_allclose(S @ n, 0.0, atol=1e-9 * np.linalg.norm(n))
    np.testing.assert_allclose(pj.tangent_projector(3.7 * n), S, atol=1e-12)
    assert np.trace(S) == np.float64(2.0) or abs(np.trace(S) - 2.0) < 1e-12


def test_zero_normal_is_no_contact():
    np.testing.assert_array_equal(pj.tangent_projector(np.zeros(3)), np.eye(3))
    np.testing.assert_array_equal(pj.normal_frame(np.zeros(3)), np.eye(3))
    N = pj.constrained_basis(np.zeros((2, 3)))
    assert N.shape == (0, 3)
    np.testing.assert_array_equal(pj.free_projector(N), np.eye(3))
    g = pj.gamma_projector(np.eye(3), np.zeros((3, 3)), np.zeros((3, 3)), np.ones(3),
                           np.ones(3), KD)
    np.testing.assert_array_equal(g, 0.0)


@given(vec)
def test_normal_frame_laws(n):
    """R(n) (6.85) is a rotation with last row n; its rows diagonalize S(n) (6.38, 6.88)."""
    assume(np.linalg.norm(n) > 1e-3)
    R = pj.normal_frame(n)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == np.float64(1.0) or abs(np.linalg.det(R) - 1.0) < 1e-12
    np.testing.assert_allclose(R[2], unit(n), atol=1e-12)
    np.testing.assert_allclose(R @ pj.tangent_projector(n) @ R.T, np.diag([1.0, 1.0, 0.0]),
                               atol=1e-12)


def test_normal_frame_at_the_poles():
    np.testing.assert_array_equal(pj.normal_frame(np.array([0.0, 0.0, 2.0])), np.eye(3))
    Rm = pj.normal_frame(np.array([0.0, 0.0, -1.0]))
    np.testing.assert_allclose(Rm @ Rm.T, np.eye(3))
    np.testing.assert_allclose(Rm[2], [0.0, 0.0, -1.0])


# -- several contacts (6.10) -------------------------------------------------------------------


def test_two_walls_project_on_their_intersection():
    """P = S(n_w) S(n_f) = S(n_f) S(n_w) for a wall and a floor (6.94)."""
    nw, nf = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    P = pj.free_projector(pj.constrained_basis(np.array([nw, nf])))
    np.testing.assert_allclose(P, pj.tangent_projector(nw) @ pj.tangent_projector(nf))
    np.testing.assert_allclose(P, pj.tangent_projector(nf) @ pj.tangent_projector(nw))
    np.testing.assert_allclose(P, np.diag([0.0, 1.0, 0.0]), atol=1e-15)


@settings(max_examples=50)
@given(vec, vec)
def test_general_two_contacts(n1, n2):
    """Free directions = complement of span{n1, n2}: P n_i = 0, P² = P, rank 1 or 2."""
    assume(np.linalg.norm(n1) > 1e-2 and np.linalg.norm(n2) > 1e-2)
    N = pj.constrained_basis(np.array([n1, n2]), merge_angle_rad=0.2)
    P = pj.free_projector(N)
    np.testing.assert_allclose(P @ P, P, atol=1e-12)
    np.testing.assert_allclose(N @ N.T, np.eye(len(N)), atol=1e-12)
    s = np.linalg.norm(np.cross(unit(n1), unit(n2)))
    if s > math.sin(0.2) + 1e-9:
        assert len(N) == 2
        np.testing.assert_allclose(P @ n1, 0.0, atol=1e-9 * np.linalg.norm(n1))
        np.testing.assert_allclose(P @ n2, 0.0, atol=1e-9 * np.linalg.norm(n2))
    elif s < math.sin(0.2) - 1e-9:
        assert len(N) == 1        # parallel contacts remove one DOF, not two


def test_three_contacts_leave_no_free_direction():
    N = pj.constrained_basis(np.array([[1.0, 0, 0], [0, 1.0, 0], [0.3, 0.2, 1.0]]))
    np.testing.assert_allclose(pj.free_projector(N), 0.0, atol=1e-12)


# -- γ (6.47/6.48/6.54) --------------------------------------------------------------------------


def _jet(fun, t, h=1e-4):
    """f, f', f'' by central differences (error O(h²))."""
    f0, fp, fm = fun(t), fun(t + h), fun(t - h)
    return f0, (fp - fm) / (2 * h), (fp - 2 * f0 + fm) / (h * h)


def _gamma_thesis(R, dR, ddR, e, de, kd):
    """Thesis γ (6.48) with E = Rᵀ: -R_nᵀ... written as -Rᵀ (R̈ e + 2 Ṙ ė + k_d Ṙ e)."""
    return -R.T @ (ddR @ e + 2 * dR @ de + kd * dR @ e)


def _n_vertical_plane(t, c=0.7):
    a = 0.6 + 0.4 * math.sin(1.3 * t)
    return np.array([math.sin(a) * math.cos(c), math.sin(a) * math.sin(c), math.cos(a)])


def test_gamma_equals_the_thesis_tangential_gamma_for_one_contact():
    """n(t) in a vertical plane: the (6.85) basis does not spin about n, and

    gamma_projector ('full') = S(n) γ_thesis (6.48 with R(n) of 6.85) = gamma_basis; the
    naive -P(P̈e + 2Ṗė + k_d Ṗe) misses the term -P Ṗ Ṗ P e (nonzero for a moving normal).
    'velocity' mode equals the same without the second-derivative terms.
    """
    rng = np.random.default_rng(11)
    for t in np.linspace(0.0, 3.0, 7):
        e, de = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.3
        P, dP, ddP = _jet(lambda s: pj.tangent_projector(_n_vertical_plane(s)), t)
        R, dR, ddR = _jet(lambda s: pj.normal_frame(_n_vertical_plane(s)), t)
        T, dT, ddT = R[:2].T, dR[:2].T, ddR[:2].T
        ours = pj.gamma_projector(P, dP, ddP, e, de, KD, 'full')
        thesis_tan = P @ _gamma_thesis(R, dR, ddR, e, de, KD)
        np.testing.assert_allclose(ours, thesis_tan, atol=1e-6)
        np.testing.assert_allclose(pj.gamma_basis(T, dT, ddT, e, de, KD), thesis_tan,
                                   atol=1e-6)
        naive = -P @ (ddP @ e + 2 * dP @ de + KD * dP @ e)
        np.testing.assert_allclose(naive - ours, P @ dP @ dP @ P @ e, atol=1e-6)
        assert np.linalg.norm(P @ dP @ dP @ P @ e) > 1e-3 * np.linalg.norm(e)
        np.testing.assert_allclose(pj.gamma_projector(P, dP, ddP, e, de, KD, 'velocity'),
                                   pj.gamma_basis(T, dT, ddT, e, de, KD, 'velocity'),
                                   atol=1e-6)


def _n_general(t):
    return unit(np.array([math.cos(0.9 * t) + 0.3, math.sin(1.7 * t), 0.8 + 0.3 * math.cos(t)]))


def _transport_rhs(s, X):
    nn, dnn, _ = _jet(_n_general, s, 1e-5)
    return -np.outer(nn, dnn @ X)


def _minimal_law_residual(T, dT, ddT, e, de, edd):
    """ë_m - (-k_p e_m - k_d ė_m) for e_m = Tᵀ e (6.40-6.45), given the closed-loop ë."""
    em = T.T @ e
    dem = dT.T @ e + T.T @ de
    ddem = ddT.T @ e + 2 * dT.T @ de + T.T @ edd
    return ddem + KP * em + KD * dem


def test_gamma_makes_the_free_error_linear_for_a_general_moving_normal():
    """Any moving n(t): with γ (ours), ë = -k_p e - k_d ė + F n + γ gives exactly
    ë_m = -k_p e_m - k_d ė_m in the non-spinning tangent basis (parallel transport along
    n(t), integrated independently); the thesis γ (6.48) does the same in its own (6.85)
    basis. The two γ differ by the spin of the (6.85) basis about n.
    """
    rng = np.random.default_rng(12)
    dt = 2e-4
    n0 = _n_general(0.0)
    T = pj.normal_frame(n0)[:2].T.copy()
    checks = 0
    for k in range(10001):
        t = k * dt
        n, dn, ddn = _jet(_n_general, t, 1e-5)
        if k % 2000 == 0 and k > 0:
            dT = -np.outer(n, dn @ T)
            ddT = -np.outer(dn, dn @ T) - np.outer(n, ddn @ T) - np.outer(n, dn @ dT)
            np.testing.assert_allclose(T.T @ T, np.eye(2), atol=1e-8)
            np.testing.assert_allclose(T.T @ n, 0.0, atol=1e-8)
            P = np.eye(3) - np.outer(n, n)
            dP = -(np.outer(dn, n) + np.outer(n, dn))
            ddP = -(np.outer(ddn, n) + 2 * np.outer(dn, dn) + np.outer(n, ddn))
            e, de = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.3
            F = 3.0
            g = pj.gamma_projector(P, dP, ddP, e, de, KD, 'full')
            np.testing.assert_allclose(g, pj.gamma_basis(T, dT, ddT, e, de, KD), atol=1e-6)
            edd = -KP * e - KD * de + F * n + g
            assert np.abs(_minimal_law_residual(T, dT, ddT, e, de, edd)).max() < 1e-5
            # Thesis γ with its basis R(n) (6.85), derivatives by differences of R(n(t)).
            R, dR, ddR = _jet(lambda s: pj.normal_frame(_n_general(s)), t, 1e-5)
            gt = _gamma_thesis(R, dR, ddR, e, de, KD)
            edd_t = -KP * e - KD * de + F * n + gt
            res = _minimal_law_residual(R[:2].T, dR[:2].T, ddR[:2].T, e, de, edd_t)
            assert np.abs(res).max() < 1e-3
            checks += 1
        # RK4 step of Ṫ = -n (ṅᵀ T): columns stay unit and ⊥ n, no spin (Tᵀ Ṫ = 0).
        f = _transport_rhs
        k1 = f(t, T)
        k2 = f(t + dt / 2, T + dt / 2 * k1)
        k3 = f(t + dt / 2, T + dt / 2 * k2)
        k4 = f(t + dt, T + dt * k3)
        T = T + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert checks == 5


def test_gamma_two_contacts_keeps_the_free_axis_linear():
    """Two moving contacts (6.10): the free axis t = n1 × n2 / |n1 × n2| is 1-D (no spin),
    so γ from the projector alone equals the basis form and ë_t = -k_p e_t - k_d ė_t."""
    def n1(s):
        return unit(np.array([1.0, 0.2 * math.sin(s), 0.1 * math.cos(2 * s)]))

    def n2(s):
        return unit(np.array([0.1 * math.sin(3 * s), 0.15, 1.0]))

    def proj(s):
        return pj.free_projector(pj.constrained_basis(np.array([n1(s), n2(s)])))

    def axis(s):
        return unit(np.cross(n1(s), n2(s)))[:, None]
    rng = np.random.default_rng(13)
    for t in (0.0, 0.4, 1.1):
        P, dP, ddP = _jet(proj, t)
        T, dT, ddT = _jet(axis, t)
        e, de = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.3
        g = pj.gamma_projector(P, dP, ddP, e, de, KD, 'full')
        np.testing.assert_allclose(g, pj.gamma_basis(T, dT, ddT, e, de, KD), atol=1e-6)
        edd = -KP * e - KD * de + 2.0 * n1(t) + 5.0 * n2(t) + g
        assert np.abs(_minimal_law_residual(T, dT, ddT, e, de, edd)).max() < 1e-4


def test_gamma_off_and_bad_mode():
    P = pj.tangent_projector(np.array([0.0, 0.0, 1.0]))
    np.testing.assert_array_equal(
        pj.gamma_projector(P, np.ones((3, 3)), np.ones((3, 3)), np.ones(3), np.ones(3), KD,
                           'off'), 0.0)
    try:
        pj.gamma_projector(P, P, P, np.ones(3), np.ones(3), KD, 'sideways')
    except ValueError as exc:
        assert 'sideways' in str(exc)
    else:
        raise AssertionError('a bad mode must raise')


# -- derivatives across ticks ------------------------------------------------------------------


def test_projector_filter_recovers_derivatives_and_resets():
    f = pj.ProjectorFilter(0.005)
    D = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]) * 0.2
    P0 = np.eye(3)
    dP = ddP = None
    for k in range(200):
        t = k * 1e-3
        dP, ddP = f.update(t, P0 + t * D, key='a')
    np.testing.assert_allclose(dP, D, atol=1e-9)
    np.testing.assert_allclose(ddP, 0.0, atol=1e-6)
    dP, ddP = f.update(0.2, np.eye(3), key='b')       # contact set changed: restart
    np.testing.assert_array_equal(dP, 0.0)
    dP2, _ = f.update(0.2, np.eye(3), key='b')        # same time again: unchanged
    np.testing.assert_array_equal(dP2, 0.0)
    # Quadratic P(t): P̈ recovered after the filter settles.
    f.reset()
    for k in range(300):
        t = k * 1e-3
        dP, ddP = f.update(t, P0 + 0.5 * t * t * D, key='c')
    np.testing.assert_allclose(ddP, D, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(vec, vec, vec, vec, st.sampled_from(['off', 'velocity', 'full']))
def test_row_versions_equal_the_array_versions(n1, n2, e, de, mode):
    """The controller's float-row fast path equals the numpy reference functions."""
    N = pj.constrained_basis(np.array([n1, n2]))
    rows = pj.constrained_basis_rows([n1.tolist(), n2.tolist()])
    np.testing.assert_allclose(np.array(rows).reshape(-1, 3), N, atol=1e-12)
    P = pj.free_projector(N)
    np.testing.assert_allclose(pj.free_projector_rows(rows), P, atol=1e-12)
    rng = np.random.default_rng(abs(hash((mode, float(e[0])))) % 2 ** 32)
    dP, ddP = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    g = pj.gamma_projector(P, dP, ddP, e, de, KD, mode)
    gr = pj.gamma_rows(P.tolist(), dP.tolist(), ddP.tolist(), e.tolist(), de.tolist(), KD, mode)
    np.testing.assert_allclose(gr, g, atol=1e-9 * (1 + np.abs(g).max()))
