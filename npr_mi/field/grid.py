"""The volumetric field: voxel grids of density σ, albedo, roughness (and normals) in a box.

Storage convention: numpy arrays indexed ``[z, y, x(, c)]`` (the layout of
``mi.Texture3f``); voxel ``(k, j, i)`` is centred at
``bbox_min + (i + 0.5, j + 0.5, k + 0.5) * voxel_size``.  Lookups are
trilinear with clamped borders.  Dr.Jit textures are built lazily and cached;
call :meth:`Field.invalidate` after changing a numpy grid in place.
"""
from __future__ import annotations

from dataclasses import dataclass, field as dc_field

import drjit as dr
import mitsuba as mi
import numpy as np


def _as_grid(a, name: str, channels: int | None) -> np.ndarray | None:
    if a is None:
        return None
    a = np.asarray(a, dtype=np.float32)
    if channels is None:
        if a.ndim != 3:
            raise ValueError(f"{name}: expected a (Z, Y, X) grid, got shape {a.shape}")
    elif a.ndim != 4 or a.shape[-1] != channels:
        raise ValueError(f"{name}: expected a (Z, Y, X, {channels}) grid, got shape {a.shape}")
    return a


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
        Coarse occupancy for empty-space skipping (covers the same box).
    meta : dict
        Free-form provenance (fit config, dataset hash, ...).
    """

    bbox_min: np.ndarray
    bbox_max: np.ndarray
    sigma: np.ndarray
    albedo: np.ndarray | None = None
    roughness: np.ndarray | None = None
    normal: np.ndarray | None = None
    occupancy: np.ndarray | None = None
    meta: dict = dc_field(default_factory=dict)

    def __post_init__(self):
        self.bbox_min = np.asarray(self.bbox_min, dtype=np.float64).reshape(3)
        self.bbox_max = np.asarray(self.bbox_max, dtype=np.float64).reshape(3)
        if not np.all(self.bbox_max > self.bbox_min):
            raise ValueError(f"bbox: max {self.bbox_max} must exceed min {self.bbox_min}")
        self.sigma = _as_grid(self.sigma, "sigma", None)
        self.albedo = _as_grid(self.albedo, "albedo", 3)
        self.roughness = _as_grid(self.roughness, "roughness", None)
        self.normal = _as_grid(self.normal, "normal", 3)
        self._tex = {}

    # --- geometry -------------------------------------------------------
    @property
    def resolution(self) -> tuple[int, int, int]:
        """(X, Y, Z) voxel counts."""
        z, y, x = self.sigma.shape
        return (x, y, z)

    @property
    def voxel_size(self) -> np.ndarray:
        return (self.bbox_max - self.bbox_min) / np.array(self.resolution, dtype=np.float64)

    def voxel_centers(self) -> np.ndarray:
        """World positions of the voxel centres, (Z, Y, X, 3) as (x, y, z)."""
        nx, ny, nz = self.resolution
        axes = [self.bbox_min[a] + (np.arange(n) + 0.5) * self.voxel_size[a]
                for a, n in enumerate((nx, ny, nz))]
        zz, yy, xx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
        return np.stack([xx, yy, zz], axis=-1)

    def invalidate(self) -> None:
        """Drop cached Dr.Jit textures (after editing a numpy grid)."""
        self._tex = {}

    # --- Dr.Jit lookups ---------------------------------------------------
    def texture(self, name: str) -> mi.Texture3f | None:
        """The cached ``mi.Texture3f`` of grid ``name`` (``sigma``, ``albedo``, ...)."""
        key = (name, mi.variant())
        if key not in self._tex:
            a = getattr(self, name)
            if a is None:
                return None
            if a.ndim == 3:
                a = a[..., None]
            self._tex[key] = mi.Texture3f(mi.TensorXf(np.ascontiguousarray(a)),
                                          filter_mode=dr.FilterMode.Linear,
                                          wrap_mode=dr.WrapMode.Clamp)
        return self._tex[key]

    def to_local(self, p: mi.Point3f) -> mi.Point3f:
        """World position → texture coordinates in [0, 1]³ over the box."""
        lo = mi.ScalarPoint3f(self.bbox_min.tolist())
        ext = mi.ScalarVector3f((self.bbox_max - self.bbox_min).tolist())
        return (p - lo) / ext

    def inside(self, p: mi.Point3f) -> mi.Bool:
        u = self.to_local(p)
        return dr.all((u >= 0) & (u <= 1))

    def eval_sigma(self, p: mi.Point3f, active: mi.Bool = True) -> mi.Float:
        """σ at world points; 0 outside the box.  NaN/negative texels read as 0."""
        v = self.texture("sigma").eval(self.to_local(p), active=active)[0]
        v = dr.fmax(v, 0.0)  # fmax drops NaN
        return dr.select(self.inside(p) & active, v, 0.0)

    def eval_albedo(self, p: mi.Point3f, active: mi.Bool = True) -> mi.Color3f:
        tex = self.texture("albedo")
        if tex is None:
            return mi.Color3f(0.8)
        v = tex.eval(self.to_local(p), active=active)
        return dr.clip(mi.Color3f(v[0], v[1], v[2]), 0.0, 1.0)

    def eval_roughness(self, p: mi.Point3f, active: mi.Bool = True) -> mi.Float:
        tex = self.texture("roughness")
        if tex is None:
            return mi.Float(1.0)
        return dr.clip(tex.eval(self.to_local(p), active=active)[0], 0.0, 1.0)

    # --- bounds -----------------------------------------------------------
    def ray_box(self, o: mi.Point3f, d: mi.Vector3f) -> tuple[mi.Float, mi.Float, mi.Bool]:
        """Entry/exit distances of rays with the box, and whether they hit it (tmin >= 0)."""
        bbox = mi.ScalarBoundingBox3f(self.bbox_min.tolist(), self.bbox_max.tolist())
        hit, t0, t1 = bbox.ray_intersect(mi.Ray3f(o, d))
        t0 = dr.fmax(t0, 0.0)
        hit = hit & (t1 > t0)
        return t0, t1, hit
