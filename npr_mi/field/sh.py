"""Real spherical harmonics up to degree 2 and the Lambertian irradiance of an SH environment.

Used for the environment light estimated when a dataset has no light
description (:func:`sh_irradiance`, after Ramamoorthi & Hanrahan 2001, "An
efficient representation for irradiance environment maps"; :func:`sh_basis`
is its basis).

All functions work on Dr.Jit arrays (``mi.Vector3f``) and on numpy arrays of
shape (..., 3) alike.
"""
from __future__ import annotations

import math

import numpy as np

#: Number of coefficients per colour channel of degree 0, 1, 2.
SH_COUNT = {0: 1, 1: 4, 2: 9}

# Convolution of a clamped cosine with band l: Â_l.
_A_HAT = (math.pi, 2.0 * math.pi / 3.0, math.pi / 4.0)
_C0 = 0.28209479177387814
_C1 = 0.4886025119029199
_C2 = 1.0925484305920792
_C20 = 0.31539156525252005
_C22 = 0.5462742152960396


def sh_count(degree: int) -> int:
    """Coefficients per channel of an SH expansion of ``degree`` (0, 1 or 2)."""
    if degree not in SH_COUNT:
        raise ValueError(f"degree: must be 0, 1 or 2, got {degree}")
    return SH_COUNT[degree]


def sh_basis(d, degree: int) -> list:
    """Real SH basis ``[Y_00, Y_1-1, Y_10, Y_11, Y_2-2, ...]`` at unit directions ``d``.

    ``d`` is a ``mi.Vector3f`` or a numpy array (..., 3).
    """
    n = sh_count(degree)
    if isinstance(d, np.ndarray):
        x, y, z = d[..., 0], d[..., 1], d[..., 2]
        one = np.ones_like(x)
    else:
        x, y, z = d.x, d.y, d.z
        one = 1.0
    out = [_C0 * one]
    if n > 1:
        out += [_C1 * y, _C1 * z, _C1 * x]
    if n > 4:
        out += [_C2 * x * y, _C2 * y * z, _C20 * (3.0 * z * z - 1.0), _C2 * x * z,
                _C22 * (x * x - y * y)]
    return out


def band_of(k: int) -> int:
    """SH band l of coefficient index ``k``."""
    return 0 if k == 0 else (1 if k < 4 else 2)


def _sh_sum(coeffs, d, degree: int, band_weight):
    """``Σ_k coeffs[k] w_{l(k)} Y_k(d)``: the SH expansion at directions ``d``, band ``l`` scaled by
    ``band_weight[l]`` (numpy directions give (..., 3))."""
    Y = sh_basis(d, degree)
    if isinstance(d, np.ndarray):
        Y = [y[..., None] for y in Y]
        coeffs = [np.asarray(c, np.float64) for c in coeffs]
    E = None
    for k, yk in enumerate(Y):
        t = coeffs[k] * (band_weight[band_of(k)] * yk)
        E = t if E is None else E + t
    return E


def sh_irradiance(coeffs, n, degree: int):
    """Irradiance E(n) of an environment with radiance SH ``coeffs`` at normals ``n``.

    Parameters
    ----------
    coeffs : sequence of colour values
        ``coeffs[k]`` is the RGB coefficient of basis function k (a ``mi.Color3f`` or (3,) array).
    n : mi.Vector3f or (..., 3) array
        Unit normals.

    Returns
    -------
    Irradiance, colour per normal ((..., 3) for numpy normals).  A constant radiance ``L`` gives ``E = π L``.
    """
    return _sh_sum(coeffs, n, degree, _A_HAT)


def sh_radiance(coeffs, d, degree: int):
    """Radiance L(d) of an environment with radiance SH ``coeffs`` toward unit directions ``d``
    (arguments and result as :func:`sh_irradiance`'s; a constant radiance ``L`` gives ``L``)."""
    return _sh_sum(coeffs, d, degree, (1.0, 1.0, 1.0))


def constant_radiance_coeffs(radiance, degree: int) -> np.ndarray:
    """SH coefficients (K, 3) of a constant environment of RGB ``radiance``."""
    c = np.zeros((sh_count(degree), 3), np.float32)
    c[0] = np.asarray(radiance, np.float32) / _C0
    return c


def constant_radiance(coeffs) -> np.ndarray:
    """RGB radiance of the constant band of SH coefficients ``coeffs`` (flat, 3 per coefficient,
    or (K, 3)): the inverse of :func:`constant_radiance_coeffs`."""
    return np.asarray(coeffs, np.float64).reshape(-1, 3)[0] * _C0
