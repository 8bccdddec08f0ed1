"""The volumetric field: voxel grids of density σ, albedo, roughness (and normals) in a box.

Storage convention: numpy arrays indexed ``[z, y, x(, c)]`` (the layout of
``mi.Texture3f``); voxel ``(k, j, i)`` is centred at
``bbox_min + (i + 0.5, j + 0.5, k + 0.5) * voxel_size``.  Lookups are
trilinear with clamped borders and return 0 density outside the box.
Dr.Jit textures are built lazily and cached; call :meth:`Field.invalidate`
after changing a numpy grid in place, or :meth:`Field.bind` to read a grid
from a Dr.Jit tensor instead: the fit binds its grad-enabled optimisation
variables, so the grids it optimises are read by the very queries every
renderer, the scan and export use.  The one σ rule: :func:`sanitize_sigma`
(numpy) and :func:`clamp_sigma` (Dr.Jit) clamp to ``[0, SIGMA_MAX]``.

Robustness: every σ texel is sanitised where it enters the field — a numpy
grid by :func:`sanitize_sigma` when its texture is built, a bound tensor by
:func:`clamp_sigma` in :meth:`Field.bind` — so lookups interpolate texels in
``[0, SIGMA_MAX]`` only: NaN, negative and ±inf texels give finite densities and
finite gradients (a NaN texel reads as 0, +inf as :data:`SIGMA_MAX`), and the
interpolation itself is the texture's plain trilinear lookup.

The sparse surface band (:mod:`npr_mi.field.band`, :attr:`Field.band`): a lattice finer than the
dense grids, stored only in bricks around the surface.  Its σ is a *residual*: in its bricks
σ = sanitised(σ_dense(p) + r(p)) with ``r`` the band's trilinear lattice value (a band of
zeros is exactly the dense field, at any lattice ratio); its albedo and normal grids, where
present, replace the dense ones in its bricks.  Everywhere else the dense grids answer; steps, finite differences and scan slices use
:attr:`Field.lattice_voxel_size`, and bounds and export read :meth:`Field.lattice_sigma`.

Lookup accounting: every σ/albedo/roughness/normal lookup traced into a
kernel increments ``Field.lookups[name]`` (a ``collections.Counter``; the shared
32-texel stencil of :meth:`Field.eval_sigma_central` counts as ``sigma_central``).  A
symbolic loop traces its body once, so the counts say which lookups a kernel
contains; the renderer's tests use them to prove that unrequested AOVs cost
nothing.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field as dc_field

import drjit as dr
import mitsuba as mi
import numpy as np

from npr_mi.jit import aligned, upload

#: Upper clamp of the density read from the grid (keeps σ·δ and ∇σ finite).
SIGMA_MAX = 1e6

#: Grid names a field may hold, with their channel counts (``None``: scalar grid).
GRIDS = {"sigma": None, "albedo": 3, "roughness": None, "normal": 3}


def _as_grid(a, name: str, channels: int | None) -> np.ndarray | None:
    if a is None:
        return None
    a = np.asarray(a, dtype=np.float32)
    if channels is None:
        if a.ndim != 3:
            raise ValueError(f"{name}: expected a (Z, Y, X) grid, got shape {a.shape}")
    elif a.ndim != 4 or a.shape[-1] != channels:
        raise ValueError(f"{name}: expected a (Z, Y, X, {channels}) grid, got shape {a.shape}")
    if min(a.shape[:3]) < 1:
        raise ValueError(f"{name}: grid is empty, shape {a.shape}")
    return a


def grid_shape(bbox_min, bbox_max, res: int, min_voxels: int = 2) -> tuple[int, int, int]:
    """(Z, Y, X) voxels of a grid of (nearly) cubic voxels over a box: ``res`` along its largest side.

    The other axes get ``res`` times their share of the largest side, rounded, and at least
    ``min_voxels`` (or ``res`` if smaller): a flat or elongated box spends no voxels on empty
    space, and a cubic box gives ``res``³.  A box whose sides are whole multiples of
    ``side / r`` (:func:`npr_mi.data.bbox.aspect_box` with ``cells = r``) gives exactly cubic
    voxels at every ``res`` that ``r`` divides.

    Parameters
    ----------
    bbox_min, bbox_max : (3,) array
        The box (x, y, z).
    res : int
        Voxels along the box's largest side (>= 1).
    min_voxels : int
        Fewest voxels on any axis.

    Returns
    -------
    (Z, Y, X) tuple of ints
    """
    ext = np.asarray(bbox_max, np.float64).reshape(3) - np.asarray(bbox_min, np.float64).reshape(3)
    if not (np.all(np.isfinite(ext)) and np.all(ext > 0)):
        raise ValueError(f"bbox: expected max > min on every axis, got extents {ext.tolist()}")
    res = int(res)
    if res < 1:
        raise ValueError(f"res: must be >= 1, got {res}")
    lo = min(res, int(min_voxels))
    n = [max(lo, min(res, int(np.floor(res * e / ext.max() + 0.5 - 1e-6)))) for e in ext]
    return (n[2], n[1], n[0])


def cell_centers(bbox_min, bbox_max, shape) -> np.ndarray:
    """World positions of the cell centres of a ``shape`` grid ((Z, Y, X), or an int for a cube)
    over the box: (Z, Y, X, 3) float64 as (x, y, z)."""
    lo = np.asarray(bbox_min, np.float64).reshape(3)
    ext = np.asarray(bbox_max, np.float64).reshape(3) - lo
    nz, ny, nx = as_shape(shape)
    ax = [lo[a] + (np.arange(n) + 0.5) / n * ext[a] for a, n in enumerate((nx, ny, nz))]
    zz, yy, xx = np.meshgrid(ax[2], ax[1], ax[0], indexing="ij")
    return np.stack([xx, yy, zz], axis=-1)


def as_shape(res) -> tuple[int, int, int]:
    """(Z, Y, X) of ``res``: an int (a cube of ``res``³ voxels) or a (Z, Y, X) shape."""
    shape = (int(res),) * 3 if np.ndim(res) == 0 else tuple(int(n) for n in res)
    if len(shape) != 3 or min(shape) < 1:
        raise ValueError(f"res: expected an int or a (Z, Y, X) shape of sizes >= 1, got {res}")
    return shape


def sanitize_sigma(sigma: np.ndarray) -> np.ndarray:
    """σ with NaN and negatives set to 0 and values clamped to ``[0, SIGMA_MAX]`` (float32)."""
    s = np.nan_to_num(np.asarray(sigma, dtype=np.float32), nan=0.0, posinf=SIGMA_MAX, neginf=0.0)
    return np.clip(s, 0.0, SIGMA_MAX).astype(np.float32)


def clamp_sigma(v):
    """The same rule on Dr.Jit values (texels, tensors): ``min(fmax(σ, 0), SIGMA_MAX)``.

    ``dr.fmax`` maps NaN to 0 (``dr.maximum`` would keep it); +inf becomes :data:`SIGMA_MAX`.
    """
    return dr.minimum(dr.fmax(v, 0.0), SIGMA_MAX)


def clamp_residual(v):
    """The band's σ residual on Dr.Jit values: NaN → 0, clamped to ``[−SIGMA_MAX, SIGMA_MAX]``."""
    return dr.clip(dr.select(dr.isnan(v), 0.0, v), -SIGMA_MAX, SIGMA_MAX)


def ray_box(bbox_min, bbox_max, o, d):
    """Entry/exit distances of Dr.Jit rays ``(o, d)`` with a box, and whether they hit it.

    ``t0`` is clamped to 0 (rays starting inside the box enter at their origin).  Rays with
    a non-finite origin or direction, and rays that miss or only touch the box, report
    ``hit = False`` with ``t0 = t1 = 0``.

    Returns
    -------
    t0, t1 : mi.Float
    hit : mi.Bool
    """
    bbox = mi.ScalarBoundingBox3f(np.asarray(bbox_min, np.float64).tolist(),
                                  np.asarray(bbox_max, np.float64).tolist())
    hit, t0, t1 = bbox.ray_intersect(mi.Ray3f(mi.Point3f(o), mi.Vector3f(d)))
    t0 = dr.fmax(t0, 0.0)
    hit = hit & (t1 > t0) & dr.isfinite(t0) & dr.isfinite(t1)
    return dr.select(hit, t0, 0.0), dr.select(hit, t1, 0.0), hit


def ray_box_np(bbox_min, bbox_max, o, d):
    """:func:`ray_box` on numpy rays ``(..., 3)``: ``(t0, t1, hit)``, ``t0`` clamped to 0.

    Axis-parallel rays (a zero direction component) are handled by a ±1e30 slope.
    """
    lo, hi = np.asarray(bbox_min, np.float64), np.asarray(bbox_max, np.float64)
    o, d = np.asarray(o, np.float64), np.asarray(d, np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = 1.0 / np.where(d == 0, 1e-30, d)
        ta = (lo - o) * inv
        tb = (hi - o) * inv
    t0 = np.maximum(np.max(np.minimum(ta, tb), axis=-1), 0.0)
    t1 = np.min(np.maximum(ta, tb), axis=-1)
    hit = np.isfinite(t0) & np.isfinite(t1) & (t1 > t0)
    return t0, t1, hit


@dataclass
class Field:
    """A radiance field on voxel grids.

    Parameters
    ----------
    bbox_min, bbox_max : (3,) array
        World-space box covered by the grids.
    sigma : (Z, Y, X) array
        Density σ (per world unit of length), >= 0.
    albedo : (Z, Y, X, 3) array, optional
        Linear RGB diffuse albedo in [0, 1].
    roughness : (Z, Y, X) array, optional
        Roughness in [0, 1]; ``None`` for a purely diffuse field.
    normal : (Z, Y, X, 3) array, optional
        A predicted normal grid; ``None`` means normals come from −∇σ.
    occupancy : (Zo, Yo, Xo) bool array, optional
        Coarse occupancy for empty-space skipping; its cells tile the box
        (see :mod:`npr_mi.field.occupancy` and :meth:`update_occupancy`).
    meta : dict
        Free-form, JSON-serialisable provenance (fit config, dataset hash, ...).
    band : Band, optional
        The sparse surface band (:class:`npr_mi.field.band.Band`): a finer lattice in the
        bricks around the surface: a residual added to σ there, and albedo and normals that
        replace the dense grids' there (``band.grids`` says which it holds).

    Notes
    -----
    Grids may have different resolutions (lookups use coordinates in [0, 1]³
    over the box); :attr:`resolution` is σ's.
    """

    bbox_min: np.ndarray
    bbox_max: np.ndarray
    sigma: np.ndarray
    albedo: np.ndarray | None = None
    roughness: np.ndarray | None = None
    normal: np.ndarray | None = None
    occupancy: np.ndarray | None = None
    meta: dict = dc_field(default_factory=dict)
    band: object = None

    def __post_init__(self):
        self.bbox_min = np.asarray(self.bbox_min, dtype=np.float64).reshape(3)
        self.bbox_max = np.asarray(self.bbox_max, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(self.bbox_min)) and np.all(np.isfinite(self.bbox_max))):
            raise ValueError(f"bbox: must be finite, got {self.bbox_min} .. {self.bbox_max}")
        if not np.all(self.bbox_max > self.bbox_min):
            raise ValueError(f"bbox: max {self.bbox_max} must exceed min {self.bbox_min}")
        self.sigma = _as_grid(self.sigma, "sigma", None)
        self.albedo = _as_grid(self.albedo, "albedo", 3)
        self.roughness = _as_grid(self.roughness, "roughness", None)
        self.normal = _as_grid(self.normal, "normal", 3)
        if self.occupancy is not None:
            occ = np.asarray(self.occupancy)
            if occ.ndim != 3 or min(occ.shape) < 1:
                raise ValueError(f"occupancy: expected a (Zo, Yo, Xo) grid, got shape {occ.shape}")
            self.occupancy = occ.astype(bool)
        self.meta = dict(self.meta or {})
        if self.band is not None:
            from .band import Band

            if not isinstance(self.band, Band):
                raise ValueError(f"band: expected a Band, got {type(self.band).__name__}")
        self._tex = {}
        self._bound = {}
        self._occ = {}
        self.lookups = Counter()

    # --- geometry -------------------------------------------------------
    @property
    def resolution(self) -> tuple[int, int, int]:
        """(X, Y, Z) voxel counts of σ."""
        z, y, x = self.sigma.shape
        return (x, y, z)

    @property
    def extent(self) -> np.ndarray:
        """Box side lengths (3,)."""
        return self.bbox_max - self.bbox_min

    @property
    def voxel_size(self) -> np.ndarray:
        return (self.bbox_max - self.bbox_min) / np.array(self.resolution, dtype=np.float64)

    @property
    def diagonal(self) -> float:
        """Length of the box diagonal (the longest chord of any ray)."""
        return float(np.linalg.norm(self.extent))

    @property
    def lattice_voxel_size(self) -> np.ndarray:
        """Side lengths of the finest voxels the field resolves: the band's where it has one.

        Steps along rays, finite differences and scan slices use it.
        """
        if self.band is not None and "sigma" in self.band.grids:
            return self.extent / np.array(self.band.shape[::-1], dtype=np.float64)
        return self.voxel_size

    def lattice_sigma(self) -> np.ndarray:
        """σ on the finest lattice the field resolves, as a dense numpy (Z, Y, X) array.

        Without a band: the sanitised σ grid.  With one: the dense grid's trilinear σ at the
        band's lattice points plus, in its bricks, the band's residual
        (cached until :meth:`invalidate`; memory ``4·Zf·Yf·Xf`` bytes, transient).  Voxel sizes
        :attr:`lattice_voxel_size`.  Bounds (the scan's occupied box and blocks) and export read it.
        """
        if self.band is None or "sigma" not in self.band.grids:
            return sanitize_sigma(self.sigma)
        key = ("lattice_sigma", mi.variant())
        hit = self._occ.get(key)
        if hit is None or hit[0] is not self.sigma:
            Z, Y, X = self.band.shape
            axes = [((np.arange(n) + 0.5) / n).astype(np.float32) for n in (X, Y, Z)]
            out = np.empty((Z, Y, X), np.float32)
            tex = self.texture("sigma")
            L = max(1, min(Z, (1 << 22) // (Y * X)))  # layers per chunk: no lattice-sized Dr.Jit arrays
            with dr.suspend_grad():
                for k0 in range(0, Z, L):
                    zz, yy, xx = np.meshgrid(axes[2][k0:k0 + L], axes[1], axes[0], indexing="ij")
                    u = mi.Point3f(mi.Float(aligned(xx.ravel())), mi.Float(aligned(yy.ravel())),
                                   mi.Float(aligned(zz.ravel())))
                    out[k0:k0 + L] = np.array(tex.eval(u)[0], np.float32).reshape(zz.shape)
            dense = self.band.to_dense("sigma", out, add=True)
            hit = (self.sigma, sanitize_sigma(dense))
            self._occ[key] = hit
        return hit[1]

    def voxel_centers(self) -> np.ndarray:
        """World positions of the voxel centres, (Z, Y, X, 3) as (x, y, z)."""
        return cell_centers(self.bbox_min, self.bbox_max, self.sigma.shape)

    def copy(self) -> "Field":
        """A deep copy of the numpy grids and meta (no cached textures or bindings)."""
        import copy

        cp = lambda a: None if a is None else np.array(a, copy=True)  # noqa: E731
        band = None
        if self.band is not None:
            from .band import Band

            b = self.band
            band = Band(b.index.copy(), b.shape, {k: v.copy() for k, v in b.grids.items()}, b.brick)
        return Field(self.bbox_min.copy(), self.bbox_max.copy(), cp(self.sigma), cp(self.albedo),
                     cp(self.roughness), cp(self.normal), cp(self.occupancy), copy.deepcopy(self.meta),
                     band=band)

    def invalidate(self) -> None:
        """Drop cached Dr.Jit textures and bindings (after editing a numpy grid)."""
        self._tex = {}
        self._bound = {}
        self._occ = {}

    def update_occupancy(self, factor: int = 4, threshold: float | None = None,
                         dilate: int = 1) -> np.ndarray:
        """Rebuild :attr:`occupancy` from the current σ grid and return it.

        See :func:`npr_mi.field.occupancy.build_occupancy` for the parameters.
        """
        from .occupancy import build_occupancy

        self.occupancy = build_occupancy(self.sigma, factor=factor, threshold=threshold,
                                         dilate=dilate, diagonal=self.diagonal)
        self._occ = {}
        return self.occupancy

    # --- Dr.Jit lookups ---------------------------------------------------
    def bind(self, name: str, tensor, sanitized: bool = False) -> None:
        """Read grid ``name`` from a Dr.Jit tensor ``(Z, Y, X, C)`` instead of the numpy array.

        The tensor may have gradients enabled (lookups are differentiable with
        respect to it); the numpy grid is left unchanged.  A σ tensor is read
        through :func:`clamp_sigma` (the field's one σ rule, applied once per bind
        rather than per lookup) unless ``sanitized`` says its values went through
        :func:`clamp_sigma` already (the fit projects its σ with it after every
        step, so it binds without adding a node to the AD graph).
        ``bind(name, None)`` removes the binding.
        """
        base = name[5:] if name.startswith("band_") else name
        if base not in GRIDS or (base != name and base == "roughness"):
            raise ValueError(f"name: unknown grid {name!r} (expected one of {', '.join(GRIDS)}, "
                             "or band_sigma, band_albedo, band_normal)")
        key = (name, mi.variant())
        self._tex.pop(key, None)
        if tensor is None:
            self._bound.pop(key, None)
            return
        shape = tuple(tensor.shape)
        ch = GRIDS[base] or 1
        if len(shape) != 4 or shape[-1] != ch:
            raise ValueError(f"{name}: expected a (Z, Y, X, {ch}) tensor, got shape {shape}")
        if base != name and (self.band is None or shape != self.band.atlas_shape(ch)):
            raise ValueError(f"{name}: the field has no band of atlas shape {shape}")
        if name == "sigma" and not sanitized:
            tensor = clamp_sigma(tensor)
        elif name == "band_sigma" and not sanitized:
            tensor = clamp_residual(tensor)
        self._bound[key] = mi.Texture3f(tensor, use_accel=False, filter_mode=dr.FilterMode.Linear,
                                        wrap_mode=dr.WrapMode.Clamp)

    def has(self, name: str) -> bool:
        """Whether grid ``name`` is present (as a numpy array or a bound tensor)."""
        if name.startswith("band_"):
            return (name, mi.variant()) in self._bound or (
                self.band is not None and name[5:] in self.band.grids)
        return (name, mi.variant()) in self._bound or getattr(self, name, None) is not None

    def texture(self, name: str) -> mi.Texture3f | None:
        """The ``mi.Texture3f`` of grid ``name`` (``sigma``, ``albedo``, ...), or ``None`` if absent.

        A tensor bound with :meth:`bind` takes precedence over the numpy grid.
        σ textures built from numpy are sanitised with :func:`sanitize_sigma`.
        """
        key = (name, mi.variant())
        if key in self._bound:
            return self._bound[key]
        if key not in self._tex:
            if name.startswith("band_"):
                a = None if self.band is None else self.band.grids.get(name[5:])
            else:
                a = getattr(self, name)
            if a is None:
                return None
            if name == "sigma":
                a = sanitize_sigma(a)
            elif name == "band_sigma":
                a = np.clip(np.nan_to_num(np.asarray(a, np.float32), nan=0.0, posinf=SIGMA_MAX,
                                          neginf=-SIGMA_MAX), -SIGMA_MAX, SIGMA_MAX)
            else:
                a = np.nan_to_num(a, nan=0.0, posinf=0.0, neginf=0.0)
            if a.ndim == 3:
                a = a[..., None]
            self._tex[key] = mi.Texture3f(mi.TensorXf(aligned(a, np.float32)),
                                          use_accel=False, filter_mode=dr.FilterMode.Linear,
                                          wrap_mode=dr.WrapMode.Clamp)
        return self._tex[key]

    def textures(self) -> tuple:
        """Every texture the field's lookups read (dense grids, band atlases) and the band's
        brick index: the inputs of a frozen kernel over the field."""
        names = ("sigma", "albedo", "roughness", "normal", "band_sigma", "band_albedo", "band_normal")
        out = tuple(t for t in (self.texture(n) for n in names) if t is not None)
        idx = self.band_index()
        return out + ((idx,) if idx is not None else ())

    def band_index(self) -> mi.Int32 | None:
        """The band's brick index (flat ``mi.Int32``, x fastest), or ``None`` without a band."""
        if self.band is None:
            return None
        key = ("band_index", mi.variant())
        if key not in self._occ:
            self._occ[key] = mi.Int32(aligned(np.ascontiguousarray(self.band.index, np.int32).ravel()))
        return self._occ[key]

    def _band_split(self, name: str, u: mi.Point3f, active):
        """``(band texture, in_band, atlas coords)`` of grid ``name`` at texture points ``u``,
        or ``None`` when the band does not refine that grid."""
        tex = self.texture("band_" + name) if self.band is not None else None
        if tex is None:
            return None
        in_band, ua = self.band.locate(u, self.band_index())
        return tex, mi.Bool(active) & in_band, ua

    def grid_shape(self, name: str) -> tuple[int, int, int] | None:
        """(Z, Y, X) of grid ``name`` (bound tensor or numpy), or ``None``."""
        tex = self.texture(name)
        if tex is None:
            return None
        return tuple(int(s) for s in tex.shape[:3])

    def to_local(self, p: mi.Point3f) -> mi.Point3f:
        """World position → texture coordinates in [0, 1]³ over the box."""
        lo = mi.ScalarPoint3f(self.bbox_min.tolist())
        inv = mi.ScalarVector3f((1.0 / (self.bbox_max - self.bbox_min)).tolist())
        return (p - lo) * inv

    def inside(self, p: mi.Point3f) -> mi.Bool:
        u = self.to_local(p)
        return dr.all((u >= 0) & (u <= 1))

    def _sigma_fetch(self, u: mi.Point3f, active, with_grad: bool):
        """Trilinear σ (and, with ``with_grad``, its gradient in texture coordinates).

        The texels are sanitised already (see :meth:`texture` and :meth:`bind`), so the
        value is the texture's own trilinear lookup; the gradient comes from the eight
        texels of the same cell.  In the band's bricks the band's lattice answers.
        """
        split = self._band_split("sigma", u, active)
        if split is None:
            return self._trilinear(self.texture("sigma"), u, active, with_grad)
        tex_b, in_b, ua = split
        v0, g0 = self._trilinear(self.texture("sigma"), u, active, with_grad)
        v1, g1 = self._trilinear(tex_b, ua, in_b, with_grad, scale=self.band.shape)
        v = clamp_sigma(v0 + v1)  # the residual: one σ rule for the sum
        if not with_grad:
            return dr.select(in_b, v, v0), None
        zf, yf, xf = self.band.shape  # the clamped border: σ is constant along the axis there
        g1 = mi.Vector3f(*(dr.select((c * n - 0.5 >= 0.0) & (c * n - 0.5 <= n - 1.0), g, 0.0)
                           for g, c, n in zip(g1, u, (xf, yf, zf))))
        g = dr.select((v > 0.0) & (v < SIGMA_MAX), g0 + g1, 0.0)
        return dr.select(in_b, v, v0), dr.select(in_b, g, g0)

    @staticmethod
    def _trilinear(tex, u: mi.Point3f, active, with_grad: bool, scale=None):
        """Trilinear lookup of channel 0 of ``tex`` at ``u`` and (``with_grad``) its gradient.

        The gradient is per unit of texture coordinate ``u`` — or, with ``scale`` (a lattice
        shape (Z, Y, X)), per unit of the coordinate over which that lattice spans the box
        (a band atlas: ``scale`` is the band's lattice shape).
        """
        if not with_grad:
            return tex.eval(u, active=active)[0], None
        zr, yr, xr = (int(s) for s in tex.shape[:3])
        zs, ys, xs = (zr, yr, xr) if scale is None else (int(s) for s in scale)
        c = [t[0] for t in tex.eval_fetch(u, active=active)]  # order: bit0 x, bit1 y, bit2 z
        pos = mi.Vector3f(u.x * xr, u.y * yr, u.z * zr) - 0.5
        f = pos - dr.floor(pos)
        fx, fy, fz = f.x, f.y, f.z
        # along x
        c00 = dr.lerp(c[0], c[1], fx)
        c10 = dr.lerp(c[2], c[3], fx)
        c01 = dr.lerp(c[4], c[5], fx)
        c11 = dr.lerp(c[6], c[7], fx)
        c0 = dr.lerp(c00, c10, fy)
        c1 = dr.lerp(c01, c11, fy)
        value = dr.lerp(c0, c1, fz)
        gz = (c1 - c0) * zs
        gy = dr.lerp(c10 - c00, c11 - c01, fz) * ys
        gx0 = dr.lerp(c[1] - c[0], c[3] - c[2], fy)
        gx1 = dr.lerp(c[5] - c[4], c[7] - c[6], fy)
        gx = dr.lerp(gx0, gx1, fz) * xs
        return value, mi.Vector3f(gx, gy, gz)

    def eval_sigma(self, p: mi.Point3f, active: mi.Bool = True) -> mi.Float:
        """σ at world points: trilinear, finite, >= 0; 0 outside the box."""
        self.lookups["sigma"] += 1
        active = mi.Bool(active) & self.inside(p)
        v, _ = self._sigma_fetch(self.to_local(p), active, with_grad=False)
        return dr.select(active, v, 0.0)

    def eval_sigma_grad(self, p: mi.Point3f, active: mi.Bool = True) -> tuple[mi.Float, mi.Vector3f]:
        """σ and its exact trilinear gradient ∇σ (world units) at world points.

        Both come from the same eight texels.  Outside the box σ = 0 and ∇σ = 0.
        The gradient is piecewise linear (discontinuous across voxel faces).
        """
        self.lookups["sigma"] += 1
        active = mi.Bool(active) & self.inside(p)
        v, g = self._sigma_fetch(self.to_local(p), active, with_grad=True)
        inv_ext = mi.ScalarVector3f((1.0 / self.extent).tolist())
        return dr.select(active, v, 0.0), dr.select(active, g * inv_ext, 0.0)

    def eval_sigma_central(self, p: mi.Point3f, active: mi.Bool = True) -> tuple[mi.Float, mi.Vector3f]:
        """σ and its central difference one σ voxel apart, ``(σ(p + hₐeₐ) − σ(p − hₐeₐ)) / 2hₐ``
        (world units), at world points: the values of :meth:`eval_sigma` at ``p`` and at the
        six points ``p ± hₐeₐ`` (0 where such a point leaves the box), differentiable.

        The seven trilinear lookups share their cells: a step of one voxel keeps the
        interpolation weights and moves the cell by one, so together they read the 32 texels
        of the centre cell and its six neighbours, gathered once each (seven texture lookups
        would read 56).  In the band's bricks the seven lookups go through :meth:`eval_sigma`.
        """
        tex = self.texture("sigma")
        if self.texture("band_sigma") is not None or tex is None:
            from .normals import central_difference_gradient

            return self.eval_sigma(p, active), central_difference_gradient(self, p, active)
        self.lookups["sigma_central"] += 1
        # the grid's shape and voxel size enter as opaque values: one kernel for every resolution
        Z, Y, X = (dr.opaque(mi.Int32, int(s)) for s in tex.shape[:3])
        arr = tex.tensor().array
        active = mi.Bool(active)
        u = self.to_local(p)
        pos = mi.Vector3f(u.x * mi.Float(X), u.y * mi.Float(Y), u.z * mi.Float(Z)) - 0.5
        base = dr.floor(pos)
        f = pos - base
        bx, by, bz = mi.Int32(base.x), mi.Int32(base.y), mi.Int32(base.z)
        # clamped texel coordinates at offsets -1 … 2 from the cell's first texel, per axis
        ix = [dr.clip(bx + k, 0, X - 1) for k in (-1, 0, 1, 2)]
        iy = [dr.clip(by + k, 0, Y - 1) * X for k in (-1, 0, 1, 2)]
        iz = [dr.clip(bz + k, 0, Z - 1) * (X * Y) for k in (-1, 0, 1, 2)]
        cache = {}

        def c(i, j, k):  # texel at offsets (i, j, k) in -1 … 2
            key = (i, j, k)
            if key not in cache:
                cache[key] = dr.gather(mi.Float, arr, mi.UInt32(ix[i + 1] + iy[j + 1] + iz[k + 1]), active)
            return cache[key]

        def trilinear(dx, dy, dz):  # σ at the point shifted by (dx, dy, dz) voxels
            def lx(j, k):
                return dr.lerp(c(dx, j + dy, k + dz), c(dx + 1, j + dy, k + dz), f.x)

            return dr.lerp(dr.lerp(lx(0, 0), lx(1, 0), f.y), dr.lerp(lx(0, 1), lx(1, 1), f.y), f.z)

        inv = [dr.rcp(mi.Float(v)) for v in (X, Y, Z)]

        def inside(dx, dy, dz):
            q = u + mi.Vector3f(dx * inv[0], dy * inv[1], dz * inv[2])
            return dr.all((q >= 0) & (q <= 1))

        def value(dx, dy, dz):
            return dr.select(inside(dx, dy, dz), trilinear(dx, dy, dz), 0.0)

        sigma = value(0, 0, 0)
        s = [dr.opaque(mi.Float, 0.5 / float(v)) for v in self.voxel_size]
        g = mi.Vector3f((value(1, 0, 0) - value(-1, 0, 0)) * s[0],
                        (value(0, 1, 0) - value(0, -1, 0)) * s[1],
                        (value(0, 0, 1) - value(0, 0, -1)) * s[2])
        return sigma, g

    def eval_sigma_cubic_grad(self, p: mi.Point3f, active: mi.Bool = True) -> mi.Vector3f:
        """∇σ of the clamped cubic B-spline of σ (smoother normals; no autodiff).

        Gradients below the round-off of the spline weights
        (``max|∂σ|·voxel <= 1e-5·σ``, e.g. in constant-density regions) are
        returned as exactly 0, so normals there take their fallback.  In the band's
        bricks (whose tiles hold no cubic stencil) the residual adds its trilinear gradient.
        """
        self.lookups["sigma_cubic"] += 1
        active = mi.Bool(active) & self.inside(p)
        u = self.to_local(p)
        split = self._band_split("sigma", u, active)
        v, g = self.texture("sigma").eval_cubic_grad(u, active=active)
        ext = [float(e) for e in self.extent]  # the gradient comes per unit texture coordinate
        g = mi.Vector3f(g[0][0] / ext[0], g[0][1] / ext[1], g[0][2] / ext[2])
        g = dr.select(dr.isfinite(g), g, 0.0)
        vox = float(np.min(self.extent / np.array(self.grid_shape("sigma")[::-1], dtype=np.float64)))
        v = clamp_sigma(dr.abs(v[0]))
        flat = dr.max(dr.abs(g)) * vox <= 1e-5 * v
        if split is not None:
            tex_b, in_b, ua = split
            vb, gb = self._trilinear(tex_b, ua, in_b, True, scale=self.band.shape)
            inv_ext = mi.ScalarVector3f((1.0 / self.extent).tolist())
            gb = dr.select(dr.isfinite(gb), gb * inv_ext, 0.0)
            g = dr.select(in_b, g + gb, g)
            v = dr.select(in_b, clamp_sigma(v + vb), v)
            flat = dr.max(dr.abs(g)) * vox <= 1e-5 * v
        return dr.select(active & ~flat, g, 0.0)

    def eval_albedo(self, p: mi.Point3f, active: mi.Bool = True) -> mi.Color3f:
        """Linear RGB albedo in [0, 1] (0.8 grey when the field has no albedo grid)."""
        tex = self.texture("albedo")
        if tex is None:
            return mi.Color3f(0.8)
        self.lookups["albedo"] += 1
        v = self._eval3("albedo", tex, self.to_local(p), active)
        return dr.clip(mi.Color3f(dr.fmax(v[0], 0.0), dr.fmax(v[1], 0.0), dr.fmax(v[2], 0.0)), 0.0, 1.0)

    def _eval3(self, name: str, tex, u: mi.Point3f, active):
        """Trilinear 3-channel lookup of grid ``name``: the band's lattice in its bricks."""
        split = self._band_split(name, u, active)
        if split is None:
            return tex.eval(u, active=active)
        tex_b, in_b, ua = split
        v0 = tex.eval(u, active=mi.Bool(active) & ~in_b)
        v1 = tex_b.eval(ua, active=in_b)
        return [dr.select(in_b, b, a) for a, b in zip(v0, v1)]

    def eval_roughness(self, p: mi.Point3f, active: mi.Bool = True) -> mi.Float:
        """Roughness in [0, 1] (1 when the field has no roughness grid)."""
        tex = self.texture("roughness")
        if tex is None:
            return mi.Float(1.0)
        self.lookups["roughness"] += 1
        return dr.clip(dr.fmax(tex.eval(self.to_local(p), active=active)[0], 0.0), 0.0, 1.0)

    def eval_normal_grid(self, p: mi.Point3f, active: mi.Bool = True) -> mi.Vector3f:
        """The raw (unnormalised) predicted normal grid at world points; 0 if there is none."""
        tex = self.texture("normal")
        if tex is None:
            return mi.Vector3f(0.0)
        self.lookups["normal"] += 1
        v = self._eval3("normal", tex, self.to_local(p), active)
        n = mi.Vector3f(v[0], v[1], v[2])
        return dr.select(dr.isfinite(n), n, 0.0)

    def eval_normal(self, p: mi.Point3f, fallback=None, active: mi.Bool = True,
                    mode: str = "auto") -> mi.Vector3f:
        """Unit normals at world points; see :func:`npr_mi.field.normals.eval_normal`."""
        from .normals import eval_normal

        return eval_normal(self, p, fallback=fallback, active=active, mode=mode)

    # --- occupancy ----------------------------------------------------------
    def occupancy_array(self) -> mi.Bool | None:
        """The occupancy grid as a flat ``mi.Bool`` (x fastest), or ``None``."""
        if self.occupancy is None:
            return None
        key = mi.variant()
        if key not in self._occ:
            self._occ[key] = upload(self.occupancy, mi.Bool, bool)
        return self._occ[key]

    # --- bounds -----------------------------------------------------------
    def ray_box(self, o: mi.Point3f, d: mi.Vector3f) -> tuple[mi.Float, mi.Float, mi.Bool]:
        """Entry/exit distances of rays with the box, and whether they hit it (tmin >= 0).

        Rays with non-finite origin or direction, and rays that miss or only
        touch the box, report ``hit = False``.
        """
        return ray_box(self.bbox_min, self.bbox_max, o, d)
