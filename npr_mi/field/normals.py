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

* :func:`central_difference_normal` — ``−∇σ/|∇σ|`` by central differences of
  the trilinear σ one voxel apart (what the fit shades its grid stages with: six σ
  reads, smoother across voxel faces than the exact trilinear gradient).
* :func:`smoothed_normals` — a numpy normal *grid* from the gradient of the
  blurred, saturated occupancy (what a fit stores; :func:`normal_blur_voxels`
  gives its blur at a resolution).

  Measured on a voxelised sphere (32³, radius 0.6, tests/test_field_render.py):
  trilinear-gradient normals are ~10° off on average — the gradient is
  piecewise constant per voxel and bends where the stencil meets empty
  texels — while cubic-gradient normals are ~3° off, at about twice the
  cost of the whole march (64 texel reads instead of 8).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy import ndimage

from npr_mi.jit import TINY, safe_normalize  # noqa: F401  (re-exported)

from .grid import SIGMA_MAX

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


def central_difference_gradient(field, p: mi.Point3f, active=True) -> mi.Vector3f:
    """∇σ at world points by central differences one voxel apart, by seven :meth:`Field.eval_sigma`
    lookups: component ``a`` is ``(σ(p + h_a e_a) − σ(p − h_a e_a)) / (2 h_a)``, ``h_a`` the σ
    voxel side along axis ``a`` (:meth:`Field.eval_sigma_central` reads the same values from
    one shared stencil)."""
    vs = field.voxel_size
    g = []
    for a in range(3):
        h = [0.0, 0.0, 0.0]
        h[a] = float(vs[a])
        off = mi.ScalarVector3f(h)
        s1 = field.eval_sigma(p + off, active)
        s0 = field.eval_sigma(p - off, active)
        g.append((s1 - s0) * float(0.5 / vs[a]))
    return mi.Vector3f(g[0], g[1], g[2])


def central_difference_normal(field, p: mi.Point3f, fallback, active=True, grad=None) -> mi.Vector3f:
    """Unit normal ``−∇σ/|∇σ|`` at world points by central differences one voxel apart.

    Each component is ``(σ(p + h_a e_a) − σ(p − h_a e_a)) / (2 h_a)`` with ``h_a`` the σ
    voxel side along axis ``a``, σ read as by :meth:`Field.eval_sigma` (so differentiable with
    respect to a bound σ tensor), from one shared stencil (:meth:`Field.eval_sigma_central`;
    ``grad``: its gradient, when the caller has it already).  Where ``|∇σ|² <= 1e-12`` the
    result is ``fallback``.
    """
    if grad is None:
        grad = field.eval_sigma_central(p, active)[1]
    n2 = dr.squared_norm(grad)
    n = -grad * dr.rsqrt(dr.fmax(n2, 1e-12))
    return dr.select(n2 > 1e-12, n, fallback)


def normal_blur_voxels(blur64: float, res: int) -> float:
    """Blur (voxels of a ``res`` grid) of the same world width as ``blur64`` voxels of a 64³ grid."""
    return float(blur64) * int(res) / 64.0


def blurred_occupancy(sigma: np.ndarray, blur: float, sigma_sat: float | None = None, dtype=np.float64):
    """``G = G_blur * o`` with ``o = min(σ/σ_sat, 1)`` (σ itself without ``sigma_sat``), and its gradient.

    σ is sanitised first (NaN reads as 0, values clamped to ``[0, SIGMA_MAX]``).  ``dtype``
    (float64, or float32 for a lattice as large as the band's) is the precision of the work.

    Returns
    -------
    G : (Z, Y, X) array of ``dtype``
    grad : (Z, Y, X, 3) array of ``dtype``
        ``∇G`` as (x, y, z) per voxel (``np.gradient``, voxel units).
    """
    if blur < 0:
        raise ValueError(f"blur: must be >= 0, got {blur}")
    if sigma_sat is not None and not sigma_sat > 0:
        raise ValueError(f"sigma_sat: must be > 0, got {sigma_sat}")
    s = np.nan_to_num(np.asarray(sigma, dtype), nan=0.0, posinf=SIGMA_MAX, neginf=0.0)
    s = np.clip(s, 0.0, SIGMA_MAX) if sigma_sat is None else np.clip(s / dtype(sigma_sat), 0.0, 1.0)
    if blur > 0:
        s = ndimage.gaussian_filter(s, blur, mode="nearest")
    gz, gy, gx = np.gradient(s)
    return s, np.stack([gx, gy, gz], axis=-1)


def smoothed_normals(sigma: np.ndarray, blur: float, sigma_sat: float | None = None,
                     dtype=np.float64) -> np.ndarray:
    """Normal grid ``−∇(G_blur * o) / |∇(G_blur * o)|`` of the occupancy ``o = min(σ/σ_sat, 1)``.

    Parameters
    ----------
    sigma : (Z, Y, X) array
        Density grid (sanitised: NaN reads as 0, values clamped to ``[0, SIGMA_MAX]``).
    blur : float
        Standard deviation of the Gaussian, in voxels (0: no blur).
    sigma_sat : float, optional
        Density at which a voxel counts as fully occupied; ``None`` differentiates σ itself.
    dtype : numpy float type
        Precision of the blur and gradient (float32 halves the memory, for the band's lattice).

    Returns
    -------
    (Z, Y, X, 3) float32 array
        Unit normals (x, y, z), ``np.gradient`` of the blurred occupancy.

    Notes
    -----
    A fitted σ ramps up behind the surface and then varies freely inside, where no image
    constrains it; saturating at ``sigma_sat`` makes the ramp alone decide the normal.  On
    spot (128³, blur 2) the test-view normal error fell from 7.6° (raw σ) to 5.7°
    (``sigma_sat`` 20), on primitives (blur 1.5) from 9.0° to 6.9°.  The blur trades noise on
    smooth surfaces against rounded creases.  Where the gradient vanishes the entry is zero
    (renderers then fall back to −d).
    """
    _, g = blurred_occupancy(sigma, blur, sigma_sat, dtype)
    return _gradient_normals(g, sigma_sat)[0]


def _gradient_normals(g: np.ndarray, sigma_sat: float | None) -> tuple[np.ndarray, np.ndarray]:
    """``−g/|g|`` as float32 (zero where ``|g|`` is below the tiny of the occupancy kind), and ``|g|``."""
    mag = np.linalg.norm(g, axis=-1)
    tiny = 1e-6 if sigma_sat is None else 1e-9
    ok = (mag > tiny)[..., None]
    return np.where(ok, -g / np.maximum(mag, tiny)[..., None], 0.0).astype(np.float32), mag


def bilateral_normals(normal: np.ndarray, weight: np.ndarray, active: np.ndarray, sigma_s: float = 3.0,
                      sigma_r: float = 15.0, iterations: int = 8, radius: int | None = None) -> np.ndarray:
    """Edge-preserving smoothing of a normal grid: an iterated joint bilateral filter.

    Each iteration replaces the normal ``n_i`` of every ``active`` lattice point by

    ``normalize( Σ_j  exp(−|x_i − x_j|² / 2σ_s²) · exp(−(1 − n_i·n_j) / (1 − cos σ_r)) · w_j · n_j )``

    over the active points ``j`` within ``radius`` voxels of ``i`` (a ball).  The range term
    gives a neighbour across a crease (normals ``σ_r`` apart or more) little say, so flat and
    smooth parts are averaged over the ball while creases and the edges of thin parts stay
    sharp.  ``w_j`` (e.g. the occupancy gradient's magnitude) lets points on the surface
    outweigh the halo around it, as the Gaussian blur of the occupancy does.

    Parameters
    ----------
    normal : (Z, Y, X, 3) array
        Unit normals (zero where undefined: such points never contribute).
    weight : (Z, Y, X) array
        Non-negative weight ``w_j`` of each point as a neighbour.
    active : (Z, Y, X) bool array
        The points that are filtered and that contribute; others keep their normal.
    sigma_s : float
        Spatial standard deviation, in voxels (> 0).
    sigma_r : float
        Range parameter, in degrees (0 < σ_r < 180): a neighbour ``σ_r`` away weighs ``1/e``.
    iterations : int
        Passes (>= 0); each starts from the previous one's normals.
    radius : int, optional
        Half-width of the ball in voxels (default ``ceil(sigma_s)``).

    Returns
    -------
    (Z, Y, X, 3) float32 array
        The filtered normals (unit where the input was non-zero).

    Notes
    -----
    One symbolic loop over the ball's offsets per pass, run on the active points only, reading
    one ``(n, w)`` record per neighbour from a padded copy of the grid that stays on the device
    between passes.  On spot's band lattice (256 × 256 × 152, 1.3 M shell points, radius 3:
    123 neighbours) eight passes take about 2.6 s on two cores, plus 1 s of set-up.

    Measured on band fits (default preset, 16 test views), against the Gaussian alone at
    3 lattice voxels: normals 12.22 → 10.06° on fandisk, 6.22 → 5.41° on primitives,
    5.18 → 4.99° on spot, 27.8 → 24.4° on bricks (light blur 1.6 voxels, ``sigma_s`` 3,
    ``sigma_r`` 15°, eight passes; the normal grid replaced after the fit).
    """
    n = np.asarray(normal, np.float32)
    if n.ndim != 4 or n.shape[-1] != 3:
        raise ValueError(f"normal: expected an array of shape (Z, Y, X, 3), got {n.shape}")
    w = np.asarray(weight, np.float32)
    act = np.asarray(active, bool)
    if w.shape != n.shape[:3] or act.shape != n.shape[:3]:
        raise ValueError(f"weight, active: expected shape {n.shape[:3]}, got {w.shape} and {act.shape}")
    if not sigma_s > 0:
        raise ValueError(f"sigma_s: must be > 0, got {sigma_s}")
    if not 0 < sigma_r < 180:
        raise ValueError(f"sigma_r: expected degrees in (0, 180), got {sigma_r}")
    if int(iterations) != iterations or iterations < 0:
        raise ValueError(f"iterations: expected an integer >= 0, got {iterations}")
    r = int(np.ceil(sigma_s - 1e-9)) if radius is None else int(radius)
    if r < 1:
        raise ValueError(f"radius: must be >= 1, got {radius}")
    out = n.copy()
    if iterations == 0 or not act.any():
        return out
    from npr_mi.jit import aligned_zeros, upload

    shape = tuple(s + 2 * r for s in n.shape[:3])
    sy, sx = shape[1] * shape[2], shape[2]
    inner = (slice(r, -r),) * 3
    pad_act = np.zeros(shape, bool)
    pad_act[inner] = act
    flat = np.flatnonzero(pad_act)
    del pad_act
    # one (n_x, n_y, n_z, w) record per padded point: a neighbour is one 16-byte gather; w is 0
    # at inactive points, undefined normals and non-finite or negative weights
    buf = aligned_zeros(shape + (4,))
    buf[inner + (slice(0, 3),)] = n
    with np.errstate(invalid="ignore"):
        ok = act & (np.abs(n).sum(-1) > 0) & np.isfinite(w) & (w > 0)
    buf[inner + (3,)] = np.where(ok, w, 0.0)
    d = np.arange(-r, r + 1)
    dz, dy, dx = (a.ravel() for a in np.meshgrid(d, d, d, indexing="ij"))
    ball = dz * dz + dy * dy + dx * dx <= r * r
    offs = (dz * sy + dy * sx + dx)[ball]
    ws = np.exp(-(dz * dz + dy * dy + dx * dx)[ball] / (2.0 * sigma_s ** 2))

    idx = upload(flat, mi.UInt32, np.uint32)
    off_t = upload(offs, mi.Int32, np.int32)
    ws_t = upload(ws)
    kr = mi.Float(1.0 / (1.0 - np.cos(np.radians(sigma_r))))
    count = mi.UInt32(len(offs))
    nbuf = mi.Float(buf.reshape(-1))  # buf stays referenced until the end: the upload may map it
    for _ in range(int(iterations)):
        ni = mi.Vector3f(dr.gather(mi.Vector4f, nbuf, idx).xyz)

        def body(k, acc):
            j = mi.UInt32(mi.Int32(idx) + dr.gather(mi.Int32, off_t, k))
            rec = dr.gather(mi.Vector4f, nbuf, j)
            nj = mi.Vector3f(rec.xyz)
            wj = dr.gather(mi.Float, ws_t, k) * rec.w * dr.exp((dr.dot(ni, nj) - 1.0) * kr)
            return k + 1, acc + wj * nj

        _, acc = dr.while_loop(state=(mi.UInt32(0), mi.Vector3f(0.0)),
                               cond=lambda k, acc: k < count, body=body)
        res, _ = safe_normalize(acc, ni)
        dr.eval(res)  # every read of this pass's normals is done before they are overwritten
        for c in range(3):
            dr.scatter(nbuf, res[c], idx * 4 + c)
    rec = dr.gather(mi.Vector4f, nbuf, idx)
    out[act] = np.stack([np.asarray(rec[c], np.float32) for c in range(3)], -1)
    return out


def filtered_normals(sigma: np.ndarray, blur: float, sigma_sat: float | None, spread: float,
                     range_deg: float, passes: int, dtype=np.float32, normal: np.ndarray | None = None) -> np.ndarray:
    """A crease-preserving normal grid: :func:`smoothed_normals` at a light ``blur``, then
    :func:`bilateral_normals` on the surface's shell.

    The Gaussian alone trades noise on smooth surfaces against rounded creases and thin parts
    (one blur cannot serve both); here it only takes the voxel-scale noise off, and the
    bilateral passes average each normal with its neighbours that face the same way.

    Parameters
    ----------
    sigma, blur, sigma_sat, dtype
        As :func:`smoothed_normals` (``blur`` in voxels of this grid).
    spread : float
        Spatial standard deviation of the bilateral filter, in voxels of this grid.
    range_deg : float
        Its range parameter in degrees (see :func:`bilateral_normals`).
    passes : int
        Bilateral passes; 0 gives :func:`smoothed_normals` of ``blur``.
    normal : (Z, Y, X, 3) array, optional
        Normals to filter instead of the occupancy's own (e.g. :func:`smoothed_normals` of σ
        itself); the shell and the neighbours' weights stay the occupancy's.

    Returns
    -------
    (Z, Y, X, 3) float32 array

    Notes
    -----
    The shell is where the blurred occupancy ``G`` lies strictly between 0.001 and 0.999;
    each neighbour weighs by ``|∇G|``, so points on the surface outweigh its halo as in the
    Gaussian of the occupancy.
    """
    G, g = blurred_occupancy(sigma, blur, sigma_sat, dtype)
    n, mag = _gradient_normals(g, sigma_sat)
    del g
    if normal is not None:
        n = np.asarray(normal, np.float32)
        if n.shape != G.shape + (3,):
            raise ValueError(f"normal: expected shape {G.shape + (3,)}, got {n.shape}")
    if passes > 0:
        shell = (G > 1e-3) & (G < 1.0 - 1e-3) & np.any(n != 0.0, axis=-1)
        del G
        n = bilateral_normals(n, mag, shell, spread, range_deg, passes)
    return n
