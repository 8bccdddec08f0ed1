"""Normals of a field: −∇σ normalised, or a predicted normal grid, with defined fallbacks.

Every normal formula of the field lives here:

* :func:`safe_normalize` — ``v / |v|`` that never produces NaN/inf (values or
  gradients): vectors that are zero, tiny or non-finite become ``fallback``.
  The vector is first rescaled by an exact power of two so that its largest
  component lies in [1, 2): neither huge (up to float max) nor tiny vectors
  over- or underflow ``|v|²``, in the values or in their derivatives.
* :func:`normal_from_gradient` — ``n = −∇σ / |∇σ|``; where ∇σ = 0 (empty or
  constant-density regions) it returns ``fallback``.
* :func:`face_forward` — flips ``n`` to the camera side of a ray direction.
* :func:`eval_normal` — unit normal at points for the three sources
  (``"gradient"``: exact trilinear gradient; ``"cubic"``: gradient of the
  cubic B-spline of σ, smoother; ``"grid"``: the predicted normal grid;
  ``"auto"``: the grid when the field has one, else the cubic gradient).

  Measured on a voxelised sphere (32³, radius 0.6, tests/test_field_render.py):
  trilinear-gradient normals are ~10° off on average — the gradient is
  piecewise constant per voxel and bends where the stencil meets empty
  texels — while cubic-gradient normals are ~3° off, at about twice the
  cost of the whole march (64 texel reads instead of 8).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

NORMAL_MODES = ("auto", "gradient", "cubic", "grid")

#: Vectors whose largest component is below this are treated as zero.
TINY = 1e-20


def safe_normalize(v: mi.Vector3f, fallback=None) -> tuple[mi.Vector3f, mi.Bool]:
    """Normalise ``v``; where it is zero, tiny or not finite, return ``fallback`` (default 0).

    Returns
    -------
    n : mi.Vector3f
        Unit vectors (or the fallback).
    valid : mi.Bool
        Where ``v`` had a direction.
    """
    v = mi.Vector3f(v)
    m = dr.max(dr.abs(v))  # horizontal max over the three components
    valid = dr.isfinite(m) & (m > TINY) & dr.all(dr.isfinite(v))
    # exact power-of-two rescaling to max|w| in [1, 2): no division (a reciprocal of ~1e38
    # is denormal and may be flushed to zero) and no over/underflow of |w|², in the
    # values or their derivatives.  2^-e is applied as two normal halves.
    m_ok = dr.select(valid, m, 1.0)
    e = (dr.reinterpret_array(mi.UInt32, m_ok) >> 23) & 0xFF   # biased exponent, 1..254
    e = mi.Int32(e) - 127
    h1 = -(e >> 1)
    h2 = -e - h1
    s1 = dr.reinterpret_array(mi.Float, mi.UInt32(h1 + 127) << 23)
    s2 = dr.reinterpret_array(mi.Float, mi.UInt32(h2 + 127) << 23)
    w = dr.select(valid, v, mi.Vector3f(1.0, 0.0, 0.0)) * s1 * s2
    n = w * dr.rsqrt(dr.fmax(dr.squared_norm(w), 1.0))
    fb = mi.Vector3f(0.0) if fallback is None else mi.Vector3f(fallback)
    return dr.select(valid, n, fb), valid


def normal_from_gradient(grad: mi.Vector3f, fallback=None) -> tuple[mi.Vector3f, mi.Bool]:
    """``−∇σ / |∇σ|`` (points out of the dense region), ``fallback`` where ∇σ = 0."""
    return safe_normalize(-mi.Vector3f(grad), fallback)


def face_forward(n: mi.Vector3f, d: mi.Vector3f) -> mi.Vector3f:
    """``n`` flipped, where needed, to face against the ray direction ``d`` (towards the camera)."""
    return dr.select(dr.dot(n, d) > 0.0, -n, n)


def resolve_mode(field, mode: str) -> str:
    """The concrete normal source for ``mode`` on ``field`` (``"auto"`` → grid or gradient)."""
    if mode not in NORMAL_MODES:
        raise ValueError(f"normals: expected one of {', '.join(NORMAL_MODES)}, got {mode!r}")
    if mode == "auto":
        return "grid" if field.has("normal") else "cubic"
    if mode == "grid" and not field.has("normal"):
        raise ValueError("normals: 'grid' requested but the field has no normal grid")
    return mode


def eval_normal(field, p: mi.Point3f, fallback=None, active=True, mode: str = "auto") -> mi.Vector3f:
    """Unit normal of ``field`` at world points ``p``.

    Parameters
    ----------
    field : Field
    p : mi.Point3f
        World positions.
    fallback : mi.Vector3f, optional
        Returned where the normal is undefined (∇σ = 0, outside the box, a
        zero normal-grid entry); defaults to the zero vector.  Renderers pass
        the direction towards the camera, ``−d``.
    mode : {"auto", "gradient", "cubic", "grid"}
        Normal source (see the module docstring).

    Returns
    -------
    mi.Vector3f
        Unit normals (not yet faced towards any camera), or ``fallback``.
    """
    n, _ = eval_normal_valid(field, p, fallback, active, resolve_mode(field, mode))
    return n


def eval_normal_valid(field, p, fallback, active, mode: str) -> tuple[mi.Vector3f, mi.Bool]:
    """:func:`eval_normal` for a resolved ``mode``, also returning where it was defined."""
    if mode == "grid":
        return safe_normalize(field.eval_normal_grid(p, active), fallback)
    if mode == "cubic":
        return normal_from_gradient(field.eval_sigma_cubic_grad(p, active), fallback)
    if mode == "gradient":
        _, g = field.eval_sigma_grad(p, active)
        return normal_from_gradient(g, fallback)
    raise ValueError(f"normals: expected one of gradient, cubic, grid, got {mode!r}")
