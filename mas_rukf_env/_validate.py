"""The validators of :mod:`mas_rukf_env.config`: each checks one field's value and raises
``ValueError`` naming the dataclass, the field and the bad value; the array aliases and the
limits that keep a valid config from asking for absurd memory (see docs/reliability.md)."""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np

Matrix = tuple[tuple[float, ...], ...]
Vector = tuple[float, ...]


def as_array(value: Any) -> np.ndarray:
    """Return a float64 copy of a config matrix or vector."""
    return np.array(value, dtype=np.float64)


def set_field(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


def fail(owner: str, name: str, value: Any, why: str) -> None:
    raise ValueError(f"{owner}.{name}={value!r}: {why}")


# Upper bounds that keep a valid config from asking for absurd memory (see docs/reliability.md).
MAX_AUKF_WINDOW = 10_000
MAX_DELAY_STEPS = 10_000
LOG10_RANGE_BOUNDS = (-15.0, 5.0)


def check_numeric(owner: str, name: str, value: Any) -> np.ndarray:
    """``value`` as a float64 array; rejects strings, bools, objects and ragged nesting."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        fail(owner, name, value, "must be a (rectangular) array of numbers")
    if raw.dtype.kind not in "iuf":
        fail(owner, name, value, f"must be numbers, got {raw.dtype.name} values")
    return raw.astype(np.float64)


def check_vector(owner: str, name: str, value: Any, length: int | None = None) -> Vector:
    arr = check_numeric(owner, name, value)
    if arr.ndim != 1:
        fail(owner, name, value, "must be one-dimensional")
    if length is not None and arr.shape[0] != length:
        fail(owner, name, value, f"must have length {length}, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        fail(owner, name, value, "must be finite")
    return tuple(float(v) for v in arr)


def check_table(owner: str, name: str, value: Any, cols: int, what: str) -> Matrix:
    """A finite ``(rows >= 1, cols)`` matrix (x_init, f_gains, fault profiles)."""
    arr = check_numeric(owner, name, value)
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] != cols or not np.all(np.isfinite(arr)):
        fail(owner, name, value, f"must be a finite {what}")
    return tuple(tuple(float(v) for v in row) for row in arr)


def check_matrix(owner: str, name: str, value: Any, n: int | None = None) -> Matrix:
    arr = check_numeric(owner, name, value)
    if arr.ndim == 1:
        arr = np.diag(arr)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        fail(owner, name, value, "must be a square matrix or the diagonal of one")
    if n is not None and arr.shape[0] != n:
        fail(owner, name, value, f"must be {n}x{n}, got {arr.shape[0]}x{arr.shape[1]}")
    if not np.all(np.isfinite(arr)):
        fail(owner, name, value, "must be finite")
    return tuple(tuple(float(v) for v in row) for row in arr)


def check_covariance(owner: str, name: str, value: Any, n: int, definite: bool = True) -> Matrix:
    mat = check_matrix(owner, name, value, n)
    arr = np.array(mat)
    if not np.allclose(arr, arr.T, rtol=1e-10, atol=1e-14):
        fail(owner, name, value, "must be symmetric")
    eig = np.linalg.eigvalsh(arr)
    if definite and eig.min() <= 0.0:
        fail(owner, name, value, f"must be positive definite (smallest eigenvalue {eig.min():.3g})")
    if not definite and eig.min() < -1e-14 * max(1.0, abs(eig.max())):
        fail(owner, name, value, f"must be positive semi-definite (smallest eigenvalue {eig.min():.3g})")
    return mat


# sim.init factorises the true noise covariances as cholesky(M + 1e-300 I) and P0 as cholesky(P0)
NOISE_CHOL_EPS = 1e-300


def cholesky_ok(arr: np.ndarray, eps: float) -> bool:
    if not np.all(np.isfinite(arr)):
        return False
    try:
        np.linalg.cholesky(arr + eps * np.eye(arr.shape[0]))
    except np.linalg.LinAlgError:
        return False
    return True


def check_factorisable(owner: str, name: str, value: Any, mat: Matrix, eps: float = NOISE_CHOL_EPS) -> Matrix:
    """``mat`` must factorise the way the core factorises it (singular PSD matrices whose
    noise-free components are correlated with others do not)."""
    if not cholesky_ok(np.array(mat), eps):
        fail(
            owner,
            name,
            value,
            "cannot be Cholesky-factorised (a singular covariance may only have noise-free "
            "components that are uncorrelated with the others)",
        )
    return mat


def check_real(owner: str, name: str, value: Any) -> float:
    """A real number (int or float, not bool or str); may be non-finite."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        fail(owner, name, value, f"must be a number, got {type(value).__name__}")
    return float(value)


def check_finite_real(owner: str, name: str, value: Any) -> float:
    v = check_real(owner, name, value)
    if not math.isfinite(v):
        fail(owner, name, value, "must be finite")
    return v


def check_positive(owner: str, name: str, value: Any, strict: bool = True) -> float:
    v = check_real(owner, name, value)
    if not math.isfinite(v) or (v <= 0.0 if strict else v < 0.0):
        fail(owner, name, value, "must be finite and " + ("> 0" if strict else ">= 0"))
    return v


def check_integer(owner: str, name: str, value: Any, lo: int, hi: int | None = None) -> int:
    ok = isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)
    if not ok or value < lo or (hi is not None and value > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        fail(owner, name, value, f"must be an integer {rng}")
    return int(value)


def check_flag(owner: str, name: str, value: Any) -> bool:
    if not isinstance(value, bool | np.bool_):
        fail(owner, name, value, f"must be a bool, got {type(value).__name__}")
    return bool(value)


def check_probability(owner: str, name: str, value: Any) -> float:
    v = check_positive(owner, name, value, strict=False)
    if v > 1.0:
        fail(owner, name, value, "must be a probability in [0, 1]")
    return v


def check_choice(owner: str, name: str, value: Any, options: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in options:
        fail(owner, name, value, f"must be one of {list(options)}")
    return str(value)


def check_range(owner: str, name: str, value: Any) -> tuple[float, float]:
    lo, hi = check_vector(owner, name, value, 2)
    if lo > hi:
        fail(owner, name, value, "must be (low, high) with low <= high")
    return (lo, hi)
