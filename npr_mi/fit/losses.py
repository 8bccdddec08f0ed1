"""The terms of the fit objective, one function each, on Dr.Jit arrays.

Per batch of ``B`` rays (rendered colour ``L`` and opacity ``A`` against the
reference ``target`` and ``alpha``):

* :func:`photometric_l1` — ``mean_rays(Σ_c |L_c − target_c|) / 3``;
* :func:`alpha_l1` — ``mean_rays |A − alpha|``;
* :func:`opacity_entropy` — ``mean_rays H(clip(A, ε, 1 − ε))`` with the binary
  entropy ``H(a) = −a ln a − (1 − a) ln(1 − a)``, ε = 1e-4;

per grid:

* :func:`total_variation` — the sum over the three axes of the mean squared
  forward difference of a ``(Z, Y, X, C)`` tensor (optionally summed over only the
  pairs of voxels :func:`tv_pairs` lists, still divided by the full count: exactly the
  whole grid's value and gradient where every other pair is constant, e.g. zero); with
  ``eps``, of the Charbonnier penalty ``√(d² + ε²) − ε`` instead of ``d²``: the L1 total
  variation, under which a step costs its height whatever its width;
* :func:`normal_prior` — the mean squared distance of a normal grid to a fixed one;

per unknown-light parameter vector (``env``: SH radiance coefficients, 3 per
basis function; ``sun_E``: the sun's RGB irradiance):

* :func:`env_negativity` — ``mean_ω Σ_c min(L_c(ω), 0)²`` over a fixed Fibonacci
  sphere of directions: the SH radiance must not go negative anywhere;
* :func:`env_directional` — ``Σ_{k in bands} |c_k|² / sg(|c_0|² + ε)`` (coefficients divided
  by their largest magnitude first, so that no square overflows): the energy of some of the
  environment's non-constant bands relative to its (gradient-stopped) constant
  band.  On band 2 (``weights.env_directional``) it has concentrated light explained by the
  sun, whose shadows the model casts, rather than by an unshadowed environment; on band 1
  (``weights.env_gradient``, 0 in the fitting presets) it would also flatten a sky's gradient;
* :func:`light_white_balance` — ``Σ_c (t_c − t̄)² / (t̄² + ε)`` (``t`` divided by its
  largest magnitude first, ``t̄`` the channel mean) for the environment's constant band
  ``t = c_0`` plus the same for the sun's irradiance ``t = E_sun``: grey lights, so that
  the colour goes to the albedo;

per set of surface voxels (:func:`surface_voxels`):

* :func:`albedo_shading_slope` — ``β²`` with ``β`` the weighted least-squares slope of the
  albedo's relative luminance ``ρ̂ = Y(ρ) / sg(mean Y(ρ))`` on the relative diffuse light
  ``ŝ = Y(D) / mean Y(D)`` (``D`` gradient-stopped): albedo independent of shading; with
  ``by_colour``, both taken relative to the means of the voxel's soft colour groups
  (:func:`colour_groups`), so that only the slope within a colour counts;

and per sample of the march (back-propagated inside the fitting integrator, so it
is a function of one sample):

* :func:`normal_consistency` — ``w · max(0, n · ω)²``: a sample's normal facing
  away from the camera, weighted by its compositing weight.

Each returns a Dr.Jit value that ``dr.backward`` differentiates; the loop
(:mod:`npr_mi.fit.loop`) multiplies it by its weight from
:class:`~npr_mi.fit.config.LossWeights`.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..field.normals import blurred_occupancy
from ..field.sh import band_of, sh_basis, sh_count
from ..jit import constant, upload

#: Opacity clip of :func:`opacity_entropy` (keeps ``log`` and its derivative finite).
ENTROPY_EPS = 1e-4
#: Directions :func:`env_negativity` checks (a Fibonacci sphere).
ENV_DIRECTIONS = 64
#: Regulariser of the light-term denominators (keeps them finite for an all-zero light).
LIGHT_EPS = 1e-6
#: ε of the Charbonnier penalty of the L1 total variation (:func:`total_variation`; albedo units).
TV_L1_EPS = 1e-3
#: Grid resolution at which ``weights.tv_albedo_l1`` and ``weights.tv_albedo_l1_sigma`` apply as
#: given.  A mean of absolute differences over an ``R³`` grid falls as ``1 / R`` for the same
#: albedo (edges have area ``∝ R²``, pairs number ``∝ R³``), so the fit multiplies it by
#: ``R / TV_L1_RES``, ``R`` the largest side of the stage's grid: the same ``∫ |∇ρ| dV`` costs the
#: same at every stage.
TV_L1_RES = 128
_Y00 = 0.28209479177387814  # the constant SH basis function


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` near-uniform unit vectors (n, 3) on the sphere (a Fibonacci lattice)."""
    i = np.arange(int(n)) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    ph = math.pi * (1.0 + math.sqrt(5.0)) * i
    return np.stack([r * np.cos(ph), r * np.sin(ph), z], -1)


def _env_coeff(env: mi.Float, k: int, c: int) -> mi.Float:
    return dr.gather(mi.Float, env, mi.UInt32(3 * k + c))


def _check_env(env, degree: int) -> int:
    K = sh_count(degree)
    if dr.width(env) != 3 * K:
        raise ValueError(f"env: expected {3 * K} values (3 per SH coefficient of degree {degree}), "
                         f"got {dr.width(env)}")
    return K


def _inv_scale(v: mi.Float) -> mi.Float:
    """``1 / max|v|`` (gradient-stopped; 1 for an all-zero vector)."""
    m = dr.max(dr.abs(dr.detach(v)))
    return dr.select(m > 1e-30, dr.rcp(dr.fmax(m, 1e-30)), 1.0)


def env_negativity(env: mi.Float, degree: int, n_dirs: int = ENV_DIRECTIONS) -> mi.Float:
    """Mean over ``n_dirs`` directions of ``Σ_c min(L_c(ω), 0)²``, ``L`` the SH radiance (one value)."""
    K = _check_env(env, degree)
    basis = constant(("sh_basis", n_dirs, degree),  # K arrays (n_dirs,)
                     lambda: tuple(sh_basis(fibonacci_sphere(n_dirs), degree)))
    total = mi.Float(0.0)
    for c in range(3):
        L = mi.Float(0.0)
        for k in range(K):
            L = L + _env_coeff(env, k, c) * basis[k]
        total = total + dr.mean(dr.square(dr.minimum(L, 0.0)))
    return total


def env_directional(env: mi.Float, degree: int, bands: tuple = (1, 2)) -> mi.Float:
    """Energy of the SH ``bands`` (of 1 and 2) over the (gradient-stopped) energy of band 0 (one value)."""
    K = _check_env(env, degree)
    if not bands or any(b not in (1, 2) for b in bands):
        raise ValueError(f"bands: expected some of 1 and 2, got {bands}")
    u = env * _inv_scale(env)  # the ratio is scale-free: O(1) values, no overflow of the squares
    dc = mi.Float(0.0)
    for c in range(3):
        dc = dc + dr.square(_env_coeff(u, 0, c))
    hi = mi.Float(0.0)
    for k in range(1, K):
        if band_of(k) in bands:
            for c in range(3):
                hi = hi + dr.square(_env_coeff(u, k, c))
    return hi / (dr.detach(dc) + LIGHT_EPS)


def _chroma(t: list) -> mi.Float:
    """``Σ_c (t_c − t̄)² / (t̄² + ε)`` of three values, after dividing them by their (gradient-
    stopped) largest magnitude: a scale-free ratio of O(1) values, so no square overflows."""
    inv = dr.detach(dr.rcp(dr.fmax(dr.fmax(dr.abs(t[0]), dr.abs(t[1])), dr.fmax(dr.abs(t[2]), 1e-30))))
    t = [tc * inv for tc in t]
    mean = (t[0] + t[1] + t[2]) / 3.0
    dev = dr.square(t[0] - mean) + dr.square(t[1] - mean) + dr.square(t[2] - mean)
    return dev / (dr.square(mean) + LIGHT_EPS)


def light_white_balance(env: mi.Float, sun_E: mi.Float | None = None) -> mi.Float:
    """Squared relative deviation from grey of each light's RGB, summed (one value).

    The environment's constant band ``env_{0,c}`` and the sun's irradiance ``sun_E_c`` each
    contribute ``Σ_c (t_c − t̄)² / (t̄² + ε)`` (``t̄`` the mean of the three channels, ``t``
    divided by its largest magnitude first).  Each light on its own, not their sum: a warm
    environment and a cool sun would add up to grey, yet light the shadows and the lit side
    of a surface in different colours.
    """
    if dr.width(env) < 3 or dr.width(env) % 3:
        raise ValueError(f"env: expected 3 values per SH coefficient, got {dr.width(env)}")
    if sun_E is not None and dr.width(sun_E) != 3:
        raise ValueError(f"sun_E: expected 3 values, got {dr.width(sun_E)}")
    total = _chroma([_env_coeff(env, 0, c) for c in range(3)])
    if sun_E is not None:
        total = total + _chroma([dr.gather(mi.Float, sun_E, mi.UInt32(c)) for c in range(3)])
    return total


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


def tv_pairs(mask: np.ndarray) -> dict:
    """The forward-difference pairs of a grid that touch ``mask``, for :func:`total_variation`.

    Parameters
    ----------
    mask : (Z, Y, X) bool array
        Voxels whose differences to their neighbours count.

    Returns
    -------
    dict
        ``shape`` (Z, Y, X) and, per axis (0 = z, 1 = y, 2 = x), the flat indices of the
        first voxel of every pair ``(v, v + e_axis)`` with ``v`` or ``v + e_axis`` in
        ``mask`` (``mi.UInt32``), the index stride of the axis and its full pair count.
    """
    m = np.asarray(mask, bool)
    if m.ndim != 3:
        raise ValueError(f"mask: expected a (Z, Y, X) grid, got shape {m.shape}")
    Z, Y, X = m.shape
    strides = (Y * X, X, 1)
    out = {"shape": m.shape, "axes": []}
    for ax in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[ax], hi[ax] = slice(None, -1), slice(1, None)
        touch = m[tuple(lo)] | m[tuple(hi)]
        first = np.zeros(m.shape, bool)
        first[tuple(lo)] = touch
        idx = np.flatnonzero(first).astype(np.uint32)
        # uploaded aligned, as every array the kernels read: one kernel whatever numpy's allocation
        out["axes"].append((upload(idx, mi.UInt32, np.uint32), strides[ax], int(touch.size)))
    return out


def total_variation(t: mi.TensorXf, pairs: dict | None = None, eps: float | None = None) -> mi.Float:
    """Sum over the three grid axes of the mean penalty of the forward differences of a (Z, Y, X, C) tensor.

    The penalty of a difference ``d`` is ``d²``, or with ``eps`` the Charbonnier (smoothed
    absolute value) ``√(d² + ε²) − ε``: an L1 total variation, which costs a step by its height
    whatever its width and so favours piecewise-constant grids.  With ``pairs`` (:func:`tv_pairs`
    of the same grid shape) only the listed pairs are summed, each axis still divided by its full
    count of pairs times ``C``.
    """
    if eps is not None and not eps > 0:
        raise ValueError(f"eps: expected > 0, got {eps}")
    pen = dr.square if eps is None else (lambda d: dr.sqrt(dr.square(d) + eps * eps) - eps)
    if len(t.shape) != 4:
        raise ValueError(f"t: expected a (Z, Y, X, C) tensor, got shape {tuple(t.shape)}")
    if pairs is not None:
        if tuple(pairs["shape"]) != tuple(t.shape[:3]):
            raise ValueError(f"pairs: made for a grid of shape {tuple(pairs['shape'])}, "
                             f"got {tuple(t.shape[:3])}")
        C = int(t.shape[3])
        total = mi.Float(0.0)
        for idx, stride, count in pairs["axes"]:
            # the stride and the mean's scale depend on the grid's shape: opaque, so that every
            # stage's grids share the same kernels
            step_ = dr.opaque(mi.UInt32, stride)
            part = mi.Float(0.0)
            for c in range(C):
                a = dr.gather(mi.Float, t.array, idx * C + c)
                b = dr.gather(mi.Float, t.array, (idx + step_) * C + c)
                part = part + dr.sum(pen(b - a))
            total = total + part * dr.opaque(mi.Float, 1.0 / (count * C))
        return total
    total = None
    for ax in range(3):
        sl_a = [slice(None)] * 4
        sl_b = [slice(None)] * 4
        sl_a[ax] = slice(1, None)
        sl_b[ax] = slice(None, -1)
        d = t[tuple(sl_a)] - t[tuple(sl_b)]
        m = dr.mean(pen(d.array))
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


#: Rec. 709 luminance weights.
LUMA = (0.2126, 0.7152, 0.0722)


def luminance(c) -> mi.Float:
    """Rec. 709 luminance ``Σ_c LUMA_c c_c`` of a ``mi.Color3f`` (or any 3-component value)."""
    return LUMA[0] * c[0] + LUMA[1] * c[1] + LUMA[2] * c[2]


def surface_voxels(sigma: np.ndarray, blur: float, sigma_sat: float, min_weight: float = 0.2) -> dict:
    """Voxels of the surface shell of a density grid, their normals and weights.

    The occupancy ``o = min(σ / σ_sat, 1)`` blurred by a Gaussian of ``blur`` voxels, ``G``
    (:func:`~npr_mi.field.normals.blurred_occupancy`, as the fit's normal grid);
    a voxel belongs to the shell where ``w = |∇G| G`` (the inner half of the ramp, where a ray's
    compositing weights lie) exceeds ``min_weight`` times its maximum.

    Returns
    -------
    dict
        ``index`` (flat (Z, Y, X) voxel indices, uint32), ``ijk`` ((M, 3) x, y, z voxel
        coordinates), ``normal`` ((M, 3) unit ``−∇G / |∇G|``), ``weight`` ((M,) float32,
        mean 1); all empty when the grid holds no surface.
    """
    if sigma_sat is None or not sigma_sat > 0:
        raise ValueError(f"sigma_sat: must be > 0, got {sigma_sat}")
    G, g = blurred_occupancy(sigma, blur, sigma_sat)
    mag = np.linalg.norm(g, axis=-1)
    w = mag * G
    top = float(w.max()) if w.size else 0.0
    keep = (w > min_weight * top) & (mag > 1e-9) if top > 0 else np.zeros(G.shape, bool)
    zyx = np.argwhere(keep)
    ww = w[keep]
    return {"index": np.ravel_multi_index(zyx.T, G.shape).astype(np.uint32) if len(zyx) else
            np.zeros(0, np.uint32),
            "ijk": zyx[:, ::-1].astype(np.float32),
            "normal": (-g[keep] / mag[keep, None]).astype(np.float32),
            "weight": (ww / ww.mean()).astype(np.float32) if len(ww) else np.zeros(0, np.float32)}


#: Hue centres (degrees) of the soft colour groups of :func:`albedo_shading_slope`.
HUE_CENTRES = (0.0, 60.0, 120.0, 180.0, 240.0, 300.0)
#: Chroma scale (:func:`chroma_hue`) of the grey group's membership ``exp(−(ρ/GREY_CHROMA)²)``.
GREY_CHROMA = 0.08
#: Concentration ``κ`` of the hue memberships ``∝ exp(κ cos(h − h_k))``: a neighbour 60° away
#: gets ``e^{−κ/2}`` of the own group's share.
HUE_KAPPA = 8.0


def chroma_hue(rgb):
    """Chroma ``ρ`` and hue (radians) of linear RGB in the plane orthogonal to grey.

    ``ρ = |(2r − g − b)/2, √3 (g − b)/2| / (r + g + b)``: 0 for grey, 1 for a primary; the
    hue is 0 at red, 2π/3 at green, 4π/3 at blue.  Shading by white light scales ``r, g, b``
    alike and changes neither.
    """
    r, g, b = rgb
    u = r - 0.5 * (g + b)
    v = (0.5 * math.sqrt(3.0)) * (g - b)
    s = dr.fmax(r + g + b, 1e-6)
    return dr.sqrt(dr.fmax(u * u + v * v, 0.0)) / s, dr.atan2(v, u)


def colour_groups(rgb) -> list:
    """Soft memberships of albedos ``rgb`` (three arrays) in colour groups: a list of arrays, one
    per group, that sum to 1 for each albedo.  The first group is grey, with membership
    ``g = exp(−(ρ/GREY_CHROMA)²)``; the rest, ``1 − g``, is shared among one group per
    :data:`HUE_CENTRES` in proportion to ``exp(κ (cos(h − h_k) − 1))``, ``κ`` =
    :data:`HUE_KAPPA` (``ρ``, ``h``: :func:`chroma_hue`)."""
    rho, h = chroma_hue(rgb)
    grey = dr.exp(-dr.square(rho * (1.0 / GREY_CHROMA)))
    e = [dr.exp(HUE_KAPPA * (dr.cos(h - math.radians(c)) - 1.0)) for c in HUE_CENTRES]
    tot = sum(e[1:], e[0])
    return [grey] + [(1.0 - grey) * x / tot for x in e]


def albedo_shading_slope(albedo: mi.TensorXf, index: mi.UInt32, shading: mi.Float,
                         weight: mi.Float, by_colour: bool = False) -> mi.Float:
    """``β²``: the squared weighted least-squares slope of relative albedo luminance on relative shading.

    Parameters
    ----------
    albedo : mi.TensorXf
        (Z, Y, X, 3) albedo grid.
    index : mi.UInt32
        Flat (Z, Y, X) indices of the voxels (e.g. :func:`surface_voxels`).
    shading : mi.Float
        Luminance of the diffuse light ``D`` at each voxel (treated as a constant).
    weight : mi.Float
        Non-negative voxel weights.
    by_colour : bool
        Measure the slope within colour groups (:func:`colour_groups` of the albedo, held
        constant): each voxel's albedo and shading are taken relative to the means of its
        groups, so that parts of different colours that happen to be lit differently (a red
        sphere in the light, a blue bar in the shade) are not pulled to one brightness.  Within a
        colour the albedo still may not follow the light.

    Returns 0 when the shading does not vary (no slope to measure).
    """
    if len(albedo.shape) != 4 or albedo.shape[3] != 3:
        raise ValueError(f"albedo: expected a (Z, Y, X, 3) tensor, got shape {tuple(albedo.shape)}")
    rgb = [dr.gather(mi.Float, albedo.array, index * 3 + c) for c in range(3)]
    y = luminance(rgb)
    s = dr.detach(shading)
    W = dr.fmax(dr.sum(weight), 1e-12)
    m_s = dr.sum(weight * s) / W
    # each voxel's references: the means of its groups, mixed by its memberships (one group of
    # every voxel without by_colour: the object's means)
    groups = colour_groups([dr.detach(c) for c in rgb]) if by_colour else [mi.Float(1.0)]
    s_ref, y_ref = mi.Float(0.0), mi.Float(0.0)
    for a in groups:
        Wk = dr.fmax(dr.sum(weight * a), 1e-12)
        s_ref += a * (dr.sum(weight * a * s) / Wk)
        y_ref += a * dr.detach(dr.sum(weight * a * y) / Wk)
    s_hat = (s - s_ref) / dr.fmax(m_s, 1e-12)  # centred even where no light reaches (m_s = 0)
    var = dr.sum(weight * s_hat * s_hat) / W
    cov = dr.sum(weight * (y / dr.fmax(y_ref, 1e-6)) * s_hat) / W
    beta = dr.select(var > 1e-8, cov / dr.fmax(var, 1e-8), 0.0)
    return dr.square(beta)
