"""The terms of the fit objective, one function each, on Dr.Jit arrays.

Per batch of ``B`` rays (rendered colour ``L`` and opacity ``A`` against the
reference ``target`` and ``alpha``):

* :func:`photometric_l1` — ``mean_rays(Σ_c |L_c − target_c|) / 3``;
* :func:`alpha_l1` — ``mean_rays |A − alpha|``;
* :func:`opacity_entropy` — ``mean_rays H(clip(A, ε, 1 − ε))`` with the binary
  entropy ``H(a) = −a ln a − (1 − a) ln(1 − a)``, ε = 1e-4;

per grid:

* :func:`total_variation` — the sum over the three axes of the mean squared
  forward difference of a ``(Z, Y, X, C)`` tensor;
* :func:`normal_prior` — the mean squared distance of a normal grid to a fixed one;

and per sample of the march (back-propagated inside the fitting integrator, so it
is a function of one sample):

* :func:`normal_consistency` — ``w · max(0, n · ω)²``: a sample's normal facing
  away from the camera, weighted by its compositing weight.

Each returns a Dr.Jit value that ``dr.backward`` differentiates; the loop
(:mod:`npr_mi.fit.loop`) multiplies it by its weight from
:class:`~npr_mi.fit.config.LossWeights`.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

#: Opacity clip of :func:`opacity_entropy` (keeps ``log`` and its derivative finite).
ENTROPY_EPS = 1e-4


def photometric_l1(L: mi.Color3f, target: mi.Color3f) -> mi.Float:
    """Mean over rays of the channel-mean absolute colour error (one value)."""
    return dr.mean(dr.sum(dr.abs(L - target)) / 3.0)


def alpha_l1(A: mi.Float, alpha: mi.Float) -> mi.Float:
    """Mean over rays of the absolute opacity error (one value)."""
    return dr.mean(dr.abs(A - alpha))


def opacity_entropy(A: mi.Float) -> mi.Float:
    """Mean over rays of the binary entropy of the opacity clipped to ``[ε, 1 − ε]`` (one value)."""
    Ac = dr.clip(A, ENTROPY_EPS, 1.0 - ENTROPY_EPS)
    return dr.mean(-(Ac * dr.log(Ac) + (1.0 - Ac) * dr.log(1.0 - Ac)))


def total_variation(t: mi.TensorXf) -> mi.Float:
    """Sum over the three grid axes of the mean squared forward difference of a (Z, Y, X, C) tensor."""
    if len(t.shape) != 4:
        raise ValueError(f"t: expected a (Z, Y, X, C) tensor, got shape {tuple(t.shape)}")
    total = None
    for ax in range(3):
        sl_a = [slice(None)] * 4
        sl_b = [slice(None)] * 4
        sl_a[ax] = slice(1, None)
        sl_b[ax] = slice(None, -1)
        d = t[tuple(sl_a)] - t[tuple(sl_b)]
        m = dr.mean(dr.square(d.array))
        total = m if total is None else total + m
    return total


def normal_prior(normal: mi.TensorXf, reference: mi.TensorXf) -> mi.Float:
    """Mean squared difference (over every entry) of a normal grid and a fixed reference grid."""
    if tuple(normal.shape) != tuple(reference.shape):
        raise ValueError(f"reference: shape {tuple(reference.shape)} does not match the normal grid "
                         f"{tuple(normal.shape)}")
    return dr.mean(dr.square((normal - reference).array))


def normal_consistency(w: mi.Float, n: mi.Vector3f, d: mi.Vector3f) -> mi.Float:
    """Per-sample normal-consistency term ``w · max(0, n · d)²`` (``d`` the ray direction)."""
    c = dr.fmax(dr.dot(n, d), 0.0)
    return w * c * c
