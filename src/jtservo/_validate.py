"""Input checks shared by every subpackage; each raises InvalidInputError naming the field."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from jtservo.exceptions import InvalidInputError, NonFiniteError, ShapeError

_F8 = np.dtype(np.float64)


def finite_array(field: str, value: ArrayLike, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """Returns ``value`` as a float array of ``shape``, or raises naming ``field``."""
    # The hot path (every command, every cycle): a float array of the right shape whose
    # sum is finite is finite (NaN and Inf propagate into the sum; a sum that overflows
    # takes the full check below).
    if type(value) is np.ndarray and value.shape == shape and value.dtype == _F8:
        # (A list's sum is faster than an array's for a few values.)
        total = sum(value.tolist()) if value.ndim == 1 else value.sum()
        if math.isfinite(total):
            return value
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ShapeError(field, f"not numeric ({exc})", f"real array of shape {shape}") from None
    if arr.shape != shape:
        raise ShapeError(field, f"shape {arr.shape}", f"shape {shape}")
    if not np.isfinite(arr).all():
        raise NonFiniteError(field, "contains NaN or Inf", "finite values")
    return arr


def finite_pair(
    names: tuple[str, str], a: ArrayLike, b: ArrayLike, n: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`finite_array` for two (n,) vectors (the servo's q and q̇), with a fast path
    for the hot loop: float arrays of the right shape whose sum is finite pass at once."""
    if (
        type(a) is np.ndarray
        and type(b) is np.ndarray
        and a.shape == (n,)
        and b.shape == (n,)
        and a.dtype == np.float64
        and b.dtype == np.float64
        and math.isfinite(a.sum() + b.sum())  # NaN and Inf propagate into the sum
    ):
        return a, b
    return finite_array(names[0], a, (n,)), finite_array(names[1], b, (n,))


def symmetric_psd(
    field: str,
    value: ArrayLike,
    n: int,
    rtol: float = 1e-9,
    error: type[InvalidInputError] = InvalidInputError,
) -> NDArray[np.float64]:
    """Returns ``value`` as an (n, n) symmetric positive semi-definite matrix, or raises."""
    # The hot path (gains are checked on every servo command, three times a cycle on the
    # catch's gain schedule): a finite float matrix whose nonzero entries are all on its
    # diagonal, none negative, is symmetric PSD (its eigenvalues are its diagonal).
    if type(value) is np.ndarray and value.shape == (n, n) and value.dtype == _F8:
        rows = value.tolist()
        if math.isfinite(sum(map(sum, rows))):
            diag = [rows[i][i] for i in range(n)]
            if np.count_nonzero(value) == sum(1 for x in diag if x) and min(diag) >= 0.0:
                return value
    try:
        K = finite_array(field, value, (n, n))
    except InvalidInputError as exc:
        if error is InvalidInputError:
            raise
        raise error(field, exc.problem, exc.allowed) from None
    scale = max(1.0, float(np.abs(K).max()))
    # (Plain max-abs tests: np.allclose costs more than the rest.)
    if float(np.abs(K - K.T).max()) > rtol * scale:
        raise error(field, "not symmetric", "symmetric positive semi-definite matrix")
    d = np.diagonal(K)
    if not np.any(K - np.diag(d)):
        eig_min = float(d.min())  # diagonal, as most gains are: the eigenvalues are d
    else:
        eig_min = float(np.linalg.eigvalsh(K).min())
    if eig_min < -rtol * scale:
        raise error(
            field,
            f"indefinite (smallest eigenvalue {eig_min:.3g})",
            "symmetric positive semi-definite matrix, all eigenvalues >= 0",
        )
    return K


_EYE3 = np.eye(3)
ROTATION_TOLERANCE = 1e-6  # |RᵀR − I| allowed: float round-off, not a sheared matrix


def rotation_matrix(
    field: str, value: ArrayLike, error: type[InvalidInputError] = InvalidInputError
) -> NDArray[np.float64]:
    """Returns ``value`` as a finite (3, 3) rotation matrix (orthonormal, det +1), or raises.

    Common memory and files can hold anything: a reflection or a sheared matrix would
    pass a finiteness check and then drive the arm somewhere wild.
    """
    if type(value) is np.ndarray and value.shape == (3, 3) and value.dtype == _F8:
        # The hot path (two rotations in every command), on floats: RᵀR − I and det.
        (a, b, c), (d, e, f), (g, h, i) = value.tolist()
        if math.isfinite(a + b + c + d + e + f + g + h + i):
            err = max(
                abs(a * a + d * d + g * g - 1.0),
                abs(b * b + e * e + h * h - 1.0),
                abs(c * c + f * f + i * i - 1.0),
                abs(a * b + d * e + g * h),
                abs(a * c + d * f + g * i),
                abs(b * c + e * f + h * i),
            )
            det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
            if err <= ROTATION_TOLERANCE and det > 0.0:
                return value
    try:
        R = finite_array(field, value, (3, 3))
    except InvalidInputError as exc:
        if error is InvalidInputError:
            raise
        raise error(field, exc.problem, exc.allowed) from None
    err = float(np.abs(R.T @ R - _EYE3).max())
    det = float(np.linalg.det(R))
    if err > ROTATION_TOLERANCE or det <= 0.0:
        raise error(
            field,
            f"not a rotation (|RᵀR − I| = {err:.3g}, det = {det:.3g})",
            f"RᵀR = I within {ROTATION_TOLERANCE}, det = +1",
        )
    return R
