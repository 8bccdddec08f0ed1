"""Normals of a field: −∇σ normalised, or a predicted normal grid, with defined fallbacks.

Every normal formula of the field lives here:

* :func:`safe_normalize` (from :mod:`npr_mi.jit`) — ``v / |v|`` that never
  produces NaN/inf (values or gradients): vectors that are zero, tiny or
  non-finite become ``fallback``.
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

from npr_mi.jit import TINY, safe_normalize  # noqa: F401  (re-exported)

NORMAL_MODES = ("auto", "gradient", "cubic", "grid")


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
