"""The leader paths in C++ (leader_sim/core/_paths.cpp) against numpy and Python floats.

The C++ repeats the arithmetic of the numpy/Python path code it replaced: each test here
runs that code (kept below and in test/paths_reference.py as the reference: numpy's BLAS
products, Python's `**`, the sums of sinusoids, the rotation chain) on the same inputs and
asserts the very same bits, for the products alone, every profile, whole path states and the
teleop integrator -- where numpy's 3x3 products and 3-vector dots round as the C++ emulates
them (`BITWISE`); on a CPU whose OpenBLAS or numpy SIMD kernels sum in another order, within
the rounding the integrator carries (`_same`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from blas_order import dot3_matches, gemm3_matches
from cell.core.transforms import cross3, pose, rpy_to_matrix
from leader_sim.core import _paths
from leader_sim.core.config import TeleopConfig
from leader_sim.core.paths import Arc, paths_from_config, RotationChain
from leader_sim.core.paths import ScalarSines, Segment, Sinusoids, TwistTeleop
import paths_reference as pr


def _bits(*arrays):
    return b''.join(np.ascontiguousarray(a, dtype=float).tobytes() for a in arrays)


# (both numpy's 3x3 products and its 3-vector dots must round as the C++ emulates them)
BITWISE = gemm3_matches() and dot3_matches()


def _same(ours, ref) -> None:
    """The very same bits where numpy's products round as measured, else close.

    (One rounding of difference per product, carried by the teleop integrator over its 3000
    steps: a few 1e-14 in poses and speeds; its accelerations divide such differences by a
    0.3 ms substep: ~1e-12 m/s^2. rtol 1e-12, atol 1e-9, far below anything physical.)
    """
    if BITWISE:
        assert _bits(*ours) == _bits(*ref)
    else:
        flat = [np.concatenate([np.ravel(np.asarray(x, dtype=float)) for x in xs])
                for xs in (ours, ref)]
        np.testing.assert_allclose(*flat, rtol=1e-12, atol=1e-9)


def _unit(rng):
    a = rng.normal(size=3)
    return a / np.linalg.norm(a)


def _sparse(rng, shape):
    """Normal numbers with some exact ±0 and ±1 (the signs of zero are compared too)."""
    a = rng.normal(size=shape)
    mask = rng.random(shape) < 0.3
    a[mask] = rng.choice([0.0, -0.0, 1.0, -1.0], int(mask.sum()))
    return a


@pytest.mark.skipif(not BITWISE, reason="this CPU's OpenBLAS kernel rounds 3x3 products "
                    'in another order (the path tests then compare within 1e-12)')
def test_products_equal_numpy_bitwise():
    """The C++ products (lfc/blas_order.hpp) through a chain: [A; the constant B] is
    R = A B; [A; a turn about x with θ = 0, θ' = 1 at τ = 0] has w = 0 + (A x) 1 (the
    sum from +0: -0 entries come out +0, so numpy's side adds 0.0 too)."""
    rng = np.random.default_rng(1)
    turn = [_paths.CHAIN_TURN, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]  # θ = sin τ
    for _ in range(3000):
        A, B, x = _sparse(rng, (3, 3)), _sparse(rng, (3, 3)), _sparse(rng, 3)
        out = _paths.chain(np.array([*A.ravel(), 1.0, _paths.CHAIN_CONSTANT, *B.ravel()]), 0.0)
        assert _bits(out[0:3]) == _bits(A.dot(B)) == _bits(A @ B)
        turn[1:4] = x.tolist()
        out = _paths.chain(np.array([*A.ravel(), 1.0, *turn]), 0.0)
        assert _bits(out[3]) == _bits(0.0 + A.dot(x)) == _bits(0.0 + A @ x)


# -- the numpy/Python path code the C++ replaced ---------------------------------------------


def _warp(T, t):
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if T <= 0.0:
        return t, 1.0, 0.0
    if t >= T:
        return t - 0.5 * T, 1.0, 0.0
    x = math.pi * t / T
    return (0.5 * t - T / (2.0 * math.pi) * math.sin(x), 0.5 * (1.0 - math.cos(x)),
            0.5 * math.pi / T * math.sin(x))


def _sinusoids(s, tau):
    if len(s.omegas) == 0:
        return s.centre.copy(), np.zeros(3), np.zeros(3)
    return pr.sinusoids(s.centre, s.amplitudes, s.omegas, s.phases, float(tau))


def _min_jerk(x):
    if x <= 0.0:
        return 0.0, 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0, 0.0
    x2 = x * x
    return (x2 * x * (10.0 - 15.0 * x + 6.0 * x2), 30.0 * x2 * (1.0 - x) ** 2,
            60.0 * x * (1.0 - x) * (1.0 - 2.0 * x))


def _segment(g, tau):
    T = g.travel_s
    if g.mode == 'once':
        s, ds, dds = _min_jerk(tau / T)
        ds, dds = ds / T, dds / (T * T)
    else:
        w = math.pi / T
        s, ds, dds = (0.5 * (1.0 - math.cos(w * tau)), 0.5 * w * math.sin(w * tau),
                      0.5 * w * w * math.cos(w * tau))
    d = g.end - g.start
    p, dp, ddp = g.start + s * d, ds * d, dds * d
    if g.extra is not None:
        e, de, dde = _sinusoids(g.extra, tau)
        p, dp, ddp = p + e, dp + de, ddp + dde
    return p, dp, ddp


def _arc(c, tau):
    phi, dphi, ddphi = pr.sines(*c.angle, tau)
    rho, drho, ddrho = pr.sines(*c.radial, tau)
    R = pr.exp_so3(c.axis, phi)
    r = R.dot(c.r0 + rho * c.u0)
    rq1 = R.dot(drho * c.u0)
    rq2 = R.dot(ddrho * c.u0)
    axr = cross3(c.axis, r)
    dp = dphi * axr + rq1
    ddp = (ddphi * axr + dphi * dphi * cross3(c.axis, axr)
           + 2.0 * dphi * cross3(c.axis, rq1) + rq2)
    return c.pivot + r, dp, ddp


def _chain(factors, tau):
    return pr.chain(factors, tau)


def _profile(prof, tau):
    if isinstance(prof, Sinusoids):
        return _sinusoids(prof, tau)
    return _segment(prof, tau) if isinstance(prof, Segment) else _arc(prof, tau)


def _state(path, t):
    tau, d1, d2 = _warp(path.ramp_s, float(t))
    p, dp, ddp = _profile(path._position, tau)
    R, w, dw = _chain(path._orientation.factors, tau)
    return (p, R, *pr.warp_derivatives(dp, ddp, w, dw, d1, d2))


# -- the C++ against it ----------------------------------------------------------------------


def _random_profiles(rng):
    sines = Sinusoids(rng.normal(size=3), rng.normal(size=(3, 3)), rng.normal(0, 2, 3),
                      rng.uniform(0, 6, 3))
    yield sines
    yield Sinusoids(np.array([-0.0, 0.5, 1.0]), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    for mode in ('once', 'back_and_forth'):
        for extra in (None, sines._replace(centre=np.zeros(3))):
            yield Segment(rng.normal(size=3), rng.normal(size=3), float(rng.uniform(0.5, 5)),
                          mode, extra)
    r0 = rng.normal(size=3)
    yield Arc(rng.normal(size=3), r0, _unit(rng), _unit(rng),
              ScalarSines(rng.normal(size=2), rng.normal(size=2), rng.uniform(0, 6, 2)),
              ScalarSines(rng.normal(size=1), rng.normal(size=1), np.zeros(1), 0.3))


def test_profiles_equal_the_numpy_profiles_bitwise():
    rng = np.random.default_rng(2)
    for _ in range(20):
        for prof in _random_profiles(rng):
            packed = prof.packed()
            # dense in [0, travel]: the min-jerk (1 - x) ** 2 differs from (1 - x)² in ~1e-3
            for tau in np.concatenate(([-1.0, 0.0], rng.uniform(-2.0, 8.0, 500))):
                _same((_paths.profile(packed, float(tau)),), _profile(prof, float(tau)))


def test_path_states_equal_the_numpy_composition_bitwise():
    rng = np.random.default_rng(3)
    specs = [{'type': 'hold'}, {'type': 'figure_eight', 'ramp_s': 0.0},
             {'type': 'line', 'end_xyz_m': [0.9, 0.1, -0.1]},
             {'type': 'line', 'end_xyz_m': [0.9, 0.1, -0.1], 'mode': 'back_and_forth'},
             {'type': 'corner', 'corner_xyz_m': [0.6, 0.85, 1.05]},
             {'type': 'smooth_random', 'seed': 7}, {'type': 'sweep', 'ramp_s': 2.5},
             {'type': 'sweep', 'radial_amplitude_m': 0.15, 'wobble': [
                 {'axis': [0, 1, 1], 'amplitude_rad': 0.2, 'period_s': 5.0}]},
             {'type': 'smooth_random', 'rpy_rad': [0.3, -1.0, 2.0], 'wobble': [
                 {'axis': [1, 0, 0], 'amplitude_rad': 0.3, 'period_s': 3.0}]}]
    for spec in specs:
        path = paths_from_config(spec)
        for t in np.concatenate(([-1.0, 0.0, 1.0, 2.5], rng.uniform(-1.0, 30.0, 200))):
            _same(path.state(float(t)), _state(path, t))


def test_rotation_chains_equal_the_numpy_chain_bitwise():
    rng = np.random.default_rng(4)
    for _ in range(100):
        factors = []
        for _ in range(int(rng.integers(0, 6))):
            if rng.random() < 0.3:
                factors.append(rpy_to_matrix(rng.uniform(-3.0, 3.0, 3)))
            else:
                k = int(rng.integers(1, 4))
                factors.append((_unit(rng), ScalarSines(
                    rng.normal(0.0, 0.5, k), rng.normal(0.0, 2.0, k), rng.uniform(0, 6, k),
                    float(rng.normal()))))
        chain = RotationChain(tuple(factors))
        for tau in rng.uniform(-5.0, 40.0, 10):
            _same((_paths.chain(chain.packed, float(tau)),), _chain(factors, float(tau)))


def test_sinusoids_equal_their_closed_form():
    """Sinusoids (one profile call into C++) against the numpy sums A sin, A ω cos, −A ω² sin
    (BLAS products: another order of summation, so within 1e-14 of |A| ~ 1 sums)."""
    rng = np.random.default_rng(7)
    for k in (1, 2, 5):
        c, A = rng.normal(size=3), rng.normal(size=(k, 3))
        w, ph = rng.normal(size=k), rng.normal(size=k)
        sin = Sinusoids(c, A, w, ph)
        for tau in rng.uniform(-5.0, 30.0, 20):
            s, co = np.sin(w * tau + ph), np.cos(w * tau + ph)
            for a, b in zip(sin(float(tau)), (c + s @ A, (co * w) @ A, -(s * w * w) @ A)):
                assert np.allclose(a, b, rtol=0.0, atol=1e-14)
    path = paths_from_config({'type': 'smooth_random'})
    for t in rng.uniform(0.0, 10.0, 20):
        s = path.state(float(t))
        assert np.allclose(s.rotation @ s.rotation.T, np.eye(3), atol=1e-12)
        assert all(np.all(np.isfinite(x)) for x in s)


def test_rotation_chain_calls_equal_the_numpy_chain():
    """RotationChain.__call__ (its leading constants multiplied out in numpy, the rest one
    call into C++) on random chains and those of the path configs."""
    rng = np.random.default_rng(8)
    chains = []
    for _ in range(200):
        factors = []
        for _ in range(int(rng.integers(0, 6))):
            if rng.random() < 0.3:
                factors.append(pr.exp_so3(_unit(rng), float(rng.uniform(-3.0, 3.0))))
            else:
                k = int(rng.integers(1, 4))
                factors.append((_unit(rng), ScalarSines(
                    rng.normal(0.0, 0.5, k), rng.normal(0.0, 2.0, k), rng.uniform(0.0, 6.3, k),
                    float(rng.normal()))))
        chains.append(tuple(factors))
    chains.append(paths_from_config({'type': 'smooth_random'})._orientation.factors)
    chains.append(paths_from_config({'type': 'sweep', 'wobble': [
        {'axis': [0, 1, 0], 'amplitude_rad': 0.2, 'period_s': 3.0}]})._orientation.factors)
    for factors in chains:
        chain = RotationChain(factors)
        for tau in rng.uniform(-5.0, 40.0, 5):
            _same(chain(float(tau)), pr.chain(factors, float(tau)))


# -- teleop ----------------------------------------------------------------------------------


def _clip_norm(x, limit):
    n = math.sqrt(float(x @ x))
    return x * (limit / n) if n > limit else x


class _NumpyTeleop:
    """TwistTeleop's integrator as numpy code: (p, R, v, w, a, α) and the command."""

    def __init__(self, T0, cfg):
        self.cfg = cfg
        self.x = [T0[:3, 3].copy(), T0[:3, :3].copy()] + [np.zeros(3) for _ in range(4)]
        self.t, self.cmd, self.was_out, self.timeouts = 0.0, None, True, 0

    def _target(self, t):
        c = self.cmd
        if c is None or t - c[0] > self.cfg.timeout_s:
            self.timeouts += (not self.was_out) and c is not None
            self.was_out = True
            return np.zeros(3), np.zeros(3)
        self.was_out = False
        lin, ang = c[1], c[2]
        if c[3] == 'tool':
            lin, ang = self.x[1] @ lin, self.x[1] @ ang
        return (_clip_norm(lin, self.cfg.max_linear_mps),
                _clip_norm(ang, self.cfg.max_angular_radps))

    def state(self, t_s):
        cfg = self.cfg
        while t_s - self.t > 1e-12:
            dt = min(cfg.substep_s, t_s - self.t)
            p, R, v, w = self.x[:4]
            v_t, w_t = self._target(self.t)
            v_new = v + _clip_norm(v_t - v, cfg.max_linear_accel_mps2 * dt)
            w_new = w + _clip_norm(w_t - w, cfg.max_angular_accel_radps2 * dt)
            p_new = p + 0.5 * (v + v_new) * dt
            clipped = np.clip(p_new, cfg.workspace_min_m, cfg.workspace_max_m)
            out = clipped != p_new
            if np.any(out):
                v_new, p_new = np.where(out, 0.0, v_new), clipped
            w_mid = 0.5 * (w + w_new)
            n = float(np.linalg.norm(w_mid))
            if n > 0.0:
                R = pr.exp_so3(w_mid / n, n * dt) @ R
            self.x = [p_new, R, v_new, w_new, (v_new - v) / dt, (w_new - w) / dt]
            self.t += dt
        return self.x


@pytest.mark.parametrize('kw', [{}, {'max_linear_accel_mps2': 500.0, 'substep_s': 0.0003,
                                     'max_angular_accel_radps2': 800.0,
                                     'workspace_max_m': (1.05, 0.9, 1.8)}])
def test_teleop_equals_the_numpy_integrator_bitwise(kw):
    rng = np.random.default_rng(5)
    cfg = TeleopConfig(**kw)
    T0 = pose(np.array([1.0, 0.0, 1.0]), rpy_to_matrix(rng.uniform(-3.0, 3.0, 3)))
    tel, ref = TwistTeleop(T0, cfg), _NumpyTeleop(T0, cfg)
    t = 0.0
    for k in range(3000):
        t += float(rng.choice([0.001, 0.0005, 0.0023, 0.0]))
        if rng.random() < 0.1 and not 1200 < k < 1600:  # with a gap: timeouts
            lin, ang = rng.normal(0.0, 0.4, 3) * rng.choice([1.0, 10.0]), rng.normal(0, 1, 3)
            frame = str(rng.choice(['world', 'tool']))
            stamp = t - float(rng.uniform(0.0, 0.05))
            tel.command(stamp, lin, ang, frame)
            ref.cmd = (stamp, lin, ang, frame)
        _same(tel.state(t), ref.state(t))
        assert tel.timeouts == ref.timeouts
    assert tel.timeouts > 0


# -- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize('packed, match', [
    ([7.0], r'profile\[0\] \(kind\) is not a known kind'),
    ([_paths.PROFILE_ONCE, 0.0, 0.0, 0.0, 1.0], 'profile ends before its end'),
    ([_paths.PROFILE_SINES, 0.0, 0.0, 0.0, 0.0, 5.0], 'profile has 1 numbers after'),
    ([_paths.PROFILE_SINES, 0.0, math.nan, 0.0, 0.0], r'profile\[2\] \(sinusoids centre\) '
     'must be finite'),
    ([_paths.PROFILE_SINES, 0.0, 0.0, 0.0, -1.0], r'\(sinusoids count\) must be a count'),
    ([[_paths.PROFILE_SINES]], 'profile must be a 1-D array')])
def test_bad_packed_profiles_are_refused_naming_the_field(packed, match):
    with pytest.raises(ValueError, match=match):
        _paths.profile(np.array(packed), 0.0)


def test_bad_chains_and_teleop_inputs_are_refused_naming_the_field():
    with pytest.raises(ValueError, match=r'chain\[10\] \(factor kind\) is not a known'):
        _paths.chain(np.array([*np.eye(3).ravel(), 1.0, 5.0]), 0.0)
    with pytest.raises(ValueError, match='chain ends before its F_0'):
        _paths.chain(np.eye(2).ravel(), 0.0)
    with pytest.raises(ValueError, match='ramp_s must be finite'):
        _paths.Path(Sinusoids(np.zeros(3), np.zeros((0, 3)), np.zeros(0), np.zeros(0)).packed(),
                    RotationChain(()).packed, math.inf)
    cfg = TeleopConfig()
    kw = {f: getattr(cfg, f) for f in TeleopConfig.__dataclass_fields__}
    with pytest.raises(ValueError, match='initial_pose must be a 4x4 pose'):
        _paths.Teleop(np.eye(3), **kw, t0_s=0.0)
    with pytest.raises(ValueError, match='workspace_min_m must be 3 numbers'):
        _paths.Teleop(np.eye(4), **{**kw, 'workspace_min_m': (0.0, 1.0)}, t0_s=0.0)
    tel = _paths.Teleop(np.eye(4), **kw, t0_s=0.0)
    with pytest.raises(ValueError, match='linear must be 3 numbers'):
        tel.command(0.0, [1.0, 2.0], [0.0, 0.0, 0.0], False)
