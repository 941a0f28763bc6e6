"""Branch-free sin/cos (:func:`fast_sin`, :func:`fast_cos`) whose loops LLVM vectorises, and the
``fma`` intrinsic they use.

Part of the fused kernel (:mod:`mas_rukf_env.core.kernel`); import these names from here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import cast

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from ._jit import njit

# ---------------------------------------------------------------------------------------------
# Fast path: branch-free sin/cos and lane-block passes that LLVM vectorises
# ---------------------------------------------------------------------------------------------
# numba here has no SVML, so a loop that calls math.sin stays scalar (one libm call per value).
# fast_sin/fast_cos have no branches, so a loop over them vectorises: reduction by pi with a
# four-part Cody-Waite split of pi (SLEEF's constants; fused multiply-adds keep each step exact),
# then SLEEF's degree-19 odd minimax polynomial for sin on [-pi/2, pi/2], with the sign from the
# quotient's parity. Measured against mpmath over |x| <= 1e5: within 1 ulp of the correctly
# rounded value (libm too); they differ from glibc's result in about a quarter of arguments, by
# 1 ulp. The fused loop redoes a filter with libm when any RK4 argument exceeds FAST_TRIG_LIMIT.

_ROUND = 6755399441055744.0  # 1.5 * 2^52: (v + _ROUND) - _ROUND rounds v to the nearest integer
_INV_PI = 0.318309886183790671537767526745028724
_PI_A = 3.1415926218032836914  # pi = _PI_A + _PI_B + _PI_C + _PI_D, each with few bits
_PI_B = 3.1786509424591713469e-08
_PI_C = 1.2246467864107188502e-16
_PI_D = 1.2736634327021899816e-24
_SP0 = -7.97255955009037868891952e-18
_SP1 = 2.81009972710863200091251e-15
_SP2 = -7.64712219118158833288484e-13
_SP3 = 1.60590430605664501629054e-10
_SP4 = -2.50521083763502045810755e-08
_SP5 = 2.75573192239198747630416e-06
_SP6 = -0.000198412698412696162806809
_SP7 = 0.00833333333333332974823815
_SP8 = -0.166666666666666657414808
FAST_TRIG_LIMIT = 1e5


@intrinsic
def _fma(typingctx, a, b, c):  # type: ignore[no-untyped-def]
    """a * b + c rounded once (``llvm.fma``): the same result in scalar and in vector code."""
    if not all(isinstance(t, types.Float) for t in (a, b, c)):
        return None
    sig = types.float64(a, b, c)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        vals = [context.cast(builder, v, t, types.float64) for v, t in zip(args, signature.args)]
        return builder.call(fn, vals)

    return sig, codegen


fma = cast("Callable[[float, float, float], float]", _fma)


@njit(cache=True, error_model="numpy")
def _reduce_pi(x: float, q: float) -> float:
    """x - q pi for an integer (or half-integer) q, exact to far below an ulp of the result."""
    r = fma(q, -_PI_A, x)
    r = fma(q, -_PI_B, r)
    r = fma(q, -_PI_C, r)
    return fma(q, -_PI_D, r)


@njit(cache=True, error_model="numpy")
def _sin_poly(r: float) -> float:
    """sin(r) for |r| <= pi/2 (SLEEF's minimax polynomial)."""
    s = r * r
    u = fma(_SP0, s, _SP1)
    u = fma(u, s, _SP2)
    u = fma(u, s, _SP3)
    u = fma(u, s, _SP4)
    u = fma(u, s, _SP5)
    u = fma(u, s, _SP6)
    u = fma(u, s, _SP7)
    u = fma(u, s, _SP8)
    return fma(s, u * r, r)


@njit(cache=True, error_model="numpy")
def fast_sin(x: float) -> float:
    """sin(x) without branches (vectorisable); within 1 ulp for |x| <= FAST_TRIG_LIMIT."""
    q = (x * _INV_PI + _ROUND) - _ROUND
    r = _reduce_pi(x, q)
    odd = q - 2.0 * np.floor(0.5 * q) != 0.0
    return _sin_poly(-r if odd else r)


@njit(cache=True, error_model="numpy")
def fast_cos(x: float) -> float:
    """cos(x) without branches (vectorisable); within 1 ulp for |x| <= FAST_TRIG_LIMIT."""
    # cos x = sin(x - (m + 1/2) pi) (-1)^(m + 1) with m = round(x / pi - 1/2)
    m = (x * _INV_PI - 0.5 + _ROUND) - _ROUND
    r = _reduce_pi(x, m + 0.5)
    even = m - 2.0 * np.floor(0.5 * m) == 0.0
    return _sin_poly(-r if even else r)


@njit(cache=True, error_model="numpy")
def trig_sin(x: float, fast: bool) -> float:
    return fast_sin(x) if fast else math.sin(x)


@njit(cache=True, error_model="numpy")
def trig_cos(x: float, fast: bool) -> float:
    return fast_cos(x) if fast else math.cos(x)


@njit(cache=True, error_model="numpy")
def max2(a: float, b: float) -> float:
    return a if a > b else b
