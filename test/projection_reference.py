"""Projected synchronization error and the feed-forward γ/β (thesis 6.2-6.10), in numpy.

The test oracle of the compiled contact terms (`follower_controller.core.fast_kernels`,
compared in ``test_fast_kernels.py``; its laws are checked in ``test_projection.py``).
Only the tests run it.

One contact (6.11): e⊥ = S(n) e, S(n) = I - n nᵀ. The thesis writes the tangent dynamics
in a minimal basis, the rows of R(n) (6.85) (E(n) = R(n)ᵀ, 6.38/6.88), and cancels the
terms of a moving normal with γ = -E (Ë⁻¹ e + 2 Ė⁻¹ ė + k_d Ė⁻¹ e) (6.47/6.48/6.54). Only
γ's tangential part acts on e⊥ (its normal part is what (6.67) assumes away), so with T the
two tangent rows of R(n) as columns:

    γ_T = -T (T̈ᵀ e + 2 Ṫᵀ ė + k_d Ṫᵀ e)                                 (`gamma_basis`)

makes e_m = Tᵀ e obey ë_m = -k_p e_m - k_d ė_m exactly, for any smooth orthonormal T of the
free directions. Multiple contacts (6.10): the free directions are the orthogonal
complement of span{active normals}, P = T Tᵀ = I - N Nᵀ (the product S(n_w) S(n_f) of 6.94
for orthogonal walls). Written with P alone (no basis to pick, no pole of R(n) at ±e_z):

    γ = -P (P̈ e + Ṗ Ṗ P e + 2 Ṗ ė + k_d Ṗ e)                            (`gamma_projector`)

which equals γ_T for the basis T that does not spin inside the free space (Tᵀ Ṫ = 0); the
term Ṗ Ṗ P e is the difference from the naive -P (P̈ e + 2 Ṗ ė + k_d Ṗ e), which leaves
ë_m = -(k_p - Ṫᵀ Ṫ) e_m - k_d ė_m. 'velocity' mode drops the second-derivative terms
(-P (2 Ṗ ė + k_d Ṗ e) = -T (2 Ṫᵀ ė + k_d Ṫᵀ e)), as the thesis runs 7.3.

β (6.93) is the same construction on the orientation error (with k_do), see controller.
"""

from __future__ import annotations

import math
import numpy as np

_EYE3 = np.eye(3)
_NO_KEY = object()
GAMMA_MODES = ('off', 'velocity', 'full')


def tangent_projector(n: np.ndarray) -> np.ndarray:
    """S(n) = I - n nᵀ / |n|² (6.11); the identity for n = 0 (no contact)."""
    n = np.asarray(n, dtype=float)
    nn = float(n @ n)
    if nn < 1e-24:
        return _EYE3.copy()
    return _EYE3 - np.outer(n, n) / nn


def normal_frame(n: np.ndarray) -> np.ndarray:
    """R(n) of (6.85): a rotation whose last row is the unit normal n.

    R(e_z) = I as the thesis defines it; R(-e_z) = diag(1, -1, -1). The first two rows span
    the tangent plane (they are the eigenvectors of S(n) for eigenvalue 1, 6.88).
    """
    n = np.asarray(n, dtype=float)
    nrm = math.sqrt(float(n @ n))
    if nrm < 1e-12:
        return _EYE3.copy()
    n1, n2, n3 = (float(x) / nrm for x in n)
    rho = math.hypot(n1, n2)
    if rho < 1e-12:
        return _EYE3.copy() if n3 > 0.0 else np.diag((1.0, -1.0, -1.0))
    return np.array(((n2 / rho, -n1 / rho, 0.0),
                     (n1 * n3 / rho, n2 * n3 / rho, -rho),
                     (n1, n2, n3)))


def constrained_basis(normals: np.ndarray, *, merge_angle_rad: float = 0.2) -> np.ndarray:
    """Orthonormal basis (m, 3) of span{normals}, strongest first (6.10).

    Gram-Schmidt in the given order; a normal within `merge_angle_rad` of the span so far
    adds no direction (two parallel walls remove one DOF, not two). Zero rows are skipped.
    """
    rows = np.asarray(normals, dtype=float).reshape(-1, 3).tolist()
    return np.array(constrained_basis_rows(rows, merge_angle_rad)).reshape(-1, 3)


def constrained_basis_rows(normals: list, merge_angle_rad: float = 0.2) -> list[list[float]]:
    """`constrained_basis` on float rows (the controller's fast path)."""
    basis: list[list[float]] = []
    tol2 = math.sin(merge_angle_rad) ** 2
    for n in normals:
        nn = n[0] * n[0] + n[1] * n[1] + n[2] * n[2]
        if nn < 1e-24:
            continue
        k = 1.0 / math.sqrt(nn)
        r = [n[0] * k, n[1] * k, n[2] * k]
        for b in basis:
            c = b[0] * r[0] + b[1] * r[1] + b[2] * r[2]
            r = [r[0] - c * b[0], r[1] - c * b[1], r[2] - c * b[2]]
        rn2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
        if rn2 > tol2:
            k = 1.0 / math.sqrt(rn2)
            basis.append([r[0] * k, r[1] * k, r[2] * k])
        if len(basis) == 3:
            break
    return basis


def free_projector(basis: np.ndarray) -> np.ndarray:
    """P = I - N Nᵀ for an orthonormal constrained basis N (rows); I when N is empty."""
    return _EYE3 - basis.T @ basis


def free_projector_rows(basis: list) -> list[list[float]]:
    """`free_projector` on float rows: P = I - Σ n nᵀ."""
    P = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    for n in basis:
        for i in range(3):
            Pi, ni = P[i], n[i]
            Pi[0] -= ni * n[0]
            Pi[1] -= ni * n[1]
            Pi[2] -= ni * n[2]
    return P


def _mv(M: list, x: list) -> list[float]:
    return [M[0][0] * x[0] + M[0][1] * x[1] + M[0][2] * x[2],
            M[1][0] * x[0] + M[1][1] * x[1] + M[1][2] * x[2],
            M[2][0] * x[0] + M[2][1] * x[1] + M[2][2] * x[2]]


def gamma_rows(P: list, dP: list, ddP: list, e: list, de: list, kd: float,
               mode: str = 'full') -> list[float]:
    """`gamma_projector` on float rows (the controller's fast path)."""
    if mode == 'off':
        return [0.0, 0.0, 0.0]
    w = _mv(dP, [2.0 * de[0] + kd * e[0], 2.0 * de[1] + kd * e[1], 2.0 * de[2] + kd * e[2]])
    if mode == 'full':
        a = _mv(ddP, e)
        b = _mv(dP, _mv(dP, _mv(P, e)))
        w = [w[0] + a[0] + b[0], w[1] + a[1] + b[1], w[2] + a[2] + b[2]]
    elif mode != 'velocity':
        raise ValueError(f'gamma mode must be one of {GAMMA_MODES}, got {mode!r}')
    g = _mv(P, w)
    return [-g[0], -g[1], -g[2]]


def gamma_projector(P: np.ndarray, dP: np.ndarray, ddP: np.ndarray, e: np.ndarray,
                    de: np.ndarray, kd: float, mode: str = 'full') -> np.ndarray:
    """Feed-forward γ that keeps the free-direction error linear (6.47 generalized).

    'full': γ = -P (P̈ e + Ṗ Ṗ P e + 2 Ṗ ė + k_d Ṗ e); 'velocity': γ = -P (2 Ṗ ė + k_d Ṗ e);
    'off': 0. γ lies in the free directions (P γ = γ), so it never pushes into a contact.
    """
    if mode == 'off':
        return np.zeros(3)
    w = dP @ (2.0 * de + kd * e)
    if mode == 'full':
        w = w + ddP @ e + dP @ (dP @ (P @ e))
    elif mode != 'velocity':
        raise ValueError(f'gamma mode must be one of {GAMMA_MODES}, got {mode!r}')
    return -(P @ w)


def gamma_basis(T: np.ndarray, dT: np.ndarray, ddT: np.ndarray, e: np.ndarray,
                de: np.ndarray, kd: float, mode: str = 'full') -> np.ndarray:
    """γ in an explicit tangent basis: -T (T̈ᵀ e + 2 Ṫᵀ ė + k_d Ṫᵀ e) (6.48, tangential part).

    Args:
        T: (3, k) orthonormal columns spanning the free directions; for one contact the
            first two rows of R(n) (6.85) transposed, i.e. E(n) without the n column.
        dT: Ṫ.
        ddT: T̈ (ignored in 'velocity' mode).
        e: position error x - x_d [m].
        de: its derivative [m/s].
        kd: k_d [1/s].
        mode: 'full', 'velocity' or 'off'.
    """
    if mode == 'off':
        return np.zeros(3)
    w = 2.0 * (dT.T @ de) + kd * (dT.T @ e)
    if mode == 'full':
        w = w + ddT.T @ e
    return -(T @ w)


def projected_error(P: np.ndarray, e: np.ndarray) -> np.ndarray:
    """e⊥ = P e: the error in the free directions (6.11, 6.94)."""
    return P @ e


class ProjectorFilter:
    """Ṗ and P̈ from the projector's history: filtered finite differences across ticks.

    First-order low-pass (time constant `tau_s`) on each difference. When the set of
    active contacts changes (`key`), P jumps: the history restarts with Ṗ = P̈ = 0.
    """

    def __init__(self, tau_s: float) -> None:
        self.tau_s = float(tau_s)
        self.reset()

    def reset(self) -> None:
        """Forget the history."""
        self._key: object = _NO_KEY
        self._t = -math.inf

    def update(self, t_s: float, P: np.ndarray, key: object) -> tuple[np.ndarray, np.ndarray]:
        """Feed P at time t_s (contacts identified by `key`); return (Ṗ, P̈)."""
        dP, ddP = self.update_rows(t_s, np.asarray(P, dtype=float).tolist(), key)
        return np.array(dP), np.array(ddP)

    def update_rows(self, t_s: float, P: list, key: object) -> tuple[list, list]:
        """`update` on float rows (3x3 nested lists); returns (Ṗ, P̈) as rows."""
        if key != self._key:
            self._key = key
            self._t = t_s
            self._P = P
            self._dP = [[0.0] * 3 for _ in range(3)]
            self._ddP = [[0.0] * 3 for _ in range(3)]
            return self._dP, self._ddP
        dt = t_s - self._t
        if dt <= 0.0:
            return self._dP, self._ddP
        a = dt / (self.tau_s + dt)
        inv = 1.0 / dt
        oP, odP, oddP = self._P, self._dP, self._ddP
        dP = [[odP[i][j] + a * ((P[i][j] - oP[i][j]) * inv - odP[i][j]) for j in range(3)]
              for i in range(3)]
        self._ddP = [[oddP[i][j] + a * ((dP[i][j] - odP[i][j]) * inv - oddP[i][j])
                      for j in range(3)] for i in range(3)]
        self._dP = dP
        self._P = P
        self._t = t_s
        return self._dP, self._ddP
