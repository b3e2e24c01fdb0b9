"""Compiled kernels for the servo's hot path: the Execution law and the rank-6 projector.

Why hand-written loops under numba rather than numpy: the arrays are 7 long, and each
numpy call costs about 1 µs of overhead on the machines this runs on, so eq. (7) written
as ~40 numpy calls took ~80 µs. The same arithmetic compiled as loops takes a few µs.
The loops need no BLAS or LAPACK. The numpy formulas they replace are what the tests
check them against (tests/test_law.py, tests/test_model.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

Array = NDArray[np.float64]

# Rows of the per-joint parameter table handed to :func:`execute`.
C1, C2, V1, V2, L1, L2, K_JL, LIMIT = range(8)
# Rows of the output table filled by :func:`execute`.
TAU, TASK, FRIC, JL, NS, RAW = range(6)


@njit(cache=True)
def world_error(p_d: Array, R_d: Array, p: Array, R: Array, err: Array) -> None:  # pragma: no cover
    """World-frame error into ``err`` (6,): [P_d − P; log(R_d Rᵀ)], as servo.cartesian_error.

    The log goes through the quaternion of R_e = R_d Rᵀ by Shepperd's method (pivot on
    the largest of trace and diagonal), which stays accurate near 0 and near π, then
    axis × angle on the shortest path (w >= 0).
    """
    Re = np.empty((3, 3))
    for i in range(3):
        err[i] = p_d[i] - p[i]
        for j in range(3):
            Re[i, j] = R_d[i, 0] * R[j, 0] + R_d[i, 1] * R[j, 1] + R_d[i, 2] * R[j, 2]
    tr = Re[0, 0] + Re[1, 1] + Re[2, 2]
    if tr >= Re[0, 0] and tr >= Re[1, 1] and tr >= Re[2, 2]:
        w4 = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        w = 0.25 * w4
        x = (Re[2, 1] - Re[1, 2]) / w4
        y = (Re[0, 2] - Re[2, 0]) / w4
        z = (Re[1, 0] - Re[0, 1]) / w4
    elif Re[0, 0] >= Re[1, 1] and Re[0, 0] >= Re[2, 2]:
        x4 = 2.0 * math.sqrt(max(1.0 + Re[0, 0] - Re[1, 1] - Re[2, 2], 0.0))
        x = 0.25 * x4
        w = (Re[2, 1] - Re[1, 2]) / x4
        y = (Re[0, 1] + Re[1, 0]) / x4
        z = (Re[0, 2] + Re[2, 0]) / x4
    elif Re[1, 1] >= Re[2, 2]:
        y4 = 2.0 * math.sqrt(max(1.0 - Re[0, 0] + Re[1, 1] - Re[2, 2], 0.0))
        y = 0.25 * y4
        w = (Re[0, 2] - Re[2, 0]) / y4
        x = (Re[0, 1] + Re[1, 0]) / y4
        z = (Re[1, 2] + Re[2, 1]) / y4
    else:
        z4 = 2.0 * math.sqrt(max(1.0 - Re[0, 0] - Re[1, 1] + Re[2, 2], 0.0))
        z = 0.25 * z4
        w = (Re[1, 0] - Re[0, 1]) / z4
        x = (Re[0, 2] + Re[2, 0]) / z4
        y = (Re[1, 2] + Re[2, 1]) / z4
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    scale = 2.0 if s < 1e-12 else 2.0 * math.atan2(s, w) / s
    err[3] = scale * x
    err[4] = scale * y
    err[5] = scale * z


@njit(cache=True)
def _det(A: Array) -> float:  # pragma: no cover - compiled
    """Determinant of a small square matrix by Gaussian elimination (A is overwritten)."""
    n = A.shape[0]
    det = 1.0
    for c in range(n):
        piv = c
        best = abs(A[c, c])
        for r in range(c + 1, n):
            if abs(A[r, c]) > best:
                best = abs(A[r, c])
                piv = r
        if best == 0.0:
            return 0.0
        if piv != c:
            for k in range(n):
                A[c, k], A[piv, k] = A[piv, k], A[c, k]
            det = -det
        det *= A[c, c]
        inv = 1.0 / A[c, c]
        for r in range(c + 1, n):
            factor = A[r, c] * inv
            if factor != 0.0:
                for k in range(c + 1, n):
                    A[r, k] -= factor * A[c, k]
    return det


@njit(cache=True)
def rank6_projector(J: Array, rtol2: float) -> tuple[Array, bool]:  # pragma: no cover
    """I − J⁺J for a (6, 7) Jacobian of full rank, as n nᵀ / |n|².

    n is the generalised cross product of J's rows, n_i = (−1)^i det(J without column i),
    so J n = 0, and |n|² = det(J Jᵀ) (Cauchy–Binet). With tr = trace(J Jᵀ) >= σ_max²,
    det(J Jᵀ) > rtol² tr⁶ guarantees σ_min² > rtol² σ_max²: no direction is lost and the
    result equals the eigen-decomposition projector. Otherwise it returns ok = False and
    the caller takes the general path.

    Returns:
        (P (7, 7), ok).
    """
    n = np.empty(7)
    sub = np.empty((6, 6))
    for i in range(7):
        for r in range(6):
            k = 0
            for c in range(7):
                if c != i:
                    sub[r, k] = J[r, c]
                    k += 1
        d = _det(sub)
        n[i] = d if i % 2 == 0 else -d
    norm2 = 0.0
    for i in range(7):
        norm2 += n[i] * n[i]
    trace = 0.0
    for r in range(6):
        for c in range(7):
            trace += J[r, c] * J[r, c]
    P = np.empty((7, 7))
    if not (norm2 > rtol2 * trace**6):
        return P, False
    for i in range(7):
        for j in range(7):
            P[i, j] = n[i] * n[j] / norm2
    return P, True


@njit(cache=True)
def execute(
    J: Array,
    err: Array,
    v_d: Array,
    xdot_filtered: Array,
    use_filtered: bool,
    Kp: Array,
    Kv: Array,
    q: Array,
    qd: Array,
    g: Array,
    P: Array,
    prm: Array,
    ns_prm: Array,
    use_ns: bool,
    out: Array,
) -> bool:  # pragma: no cover - compiled
    """Seed eq. (7) for any task Jacobian J (m, 7); fills ``out`` (6, 7).

    τ = Jᵀ{Kp err + Kv(v_d − ẋ)} + τ_gravity + τ_fric + τ_jl + P τ₀, saturated.
    ẋ = J q̇ (eq. 2), or ``xdot_filtered`` when a compensator filtered it. τ₀ is the
    self-motion vector: −d q̇, with −k(q_j − centre) added at joint j.

    Args:
        prm: (8, 7) rows c1, c2, v1, v2, l1, l2, k_jl, torque limit.
        ns_prm: (4,) k, centre, damping, joint index.
        out: (6, 7) rows τ, τ_task, τ_fric, τ_jl, τ_ns, τ_raw (before saturation).

    Returns:
        False when the unsaturated torque is not finite (then nothing may be sent).
    """
    m = J.shape[0]
    xdot = np.empty(m)
    for i in range(m):
        if use_filtered:
            xdot[i] = xdot_filtered[i]
        else:
            s = 0.0
            for j in range(7):
                s += J[i, j] * qd[j]
            xdot[i] = s
    f = np.empty(m)
    for i in range(m):
        s = 0.0
        for j in range(m):
            s += Kp[i, j] * err[j] + Kv[i, j] * (v_d[j] - xdot[j])
        f[i] = s
    tau0 = np.zeros(7)
    if use_ns:
        joint = int(ns_prm[3])
        for j in range(7):
            tau0[j] = -ns_prm[2] * qd[j]
        tau0[joint] -= ns_prm[0] * (q[joint] - ns_prm[1])
    finite = True
    for j in range(7):
        task = 0.0
        for i in range(m):
            task += J[i, j] * f[i]
        if qd[j] > prm[V1, j]:
            fric = prm[C1, j]
        elif qd[j] < prm[V2, j]:
            fric = prm[C2, j]
        else:
            fric = 0.0
        jl = prm[K_JL, j] * (min(max(q[j], prm[L2, j]), prm[L1, j]) - q[j])
        ns = 0.0
        if use_ns:
            for k in range(7):
                ns += P[j, k] * tau0[k]
        raw = task + g[j] + fric + jl + ns
        if not math.isfinite(raw):
            finite = False
        lim = prm[LIMIT, j]
        out[TAU, j] = min(max(raw, -lim), lim)
        out[TASK, j] = task
        out[FRIC, j] = fric
        out[JL, j] = jl
        out[NS, j] = ns
        out[RAW, j] = raw
    return finite
