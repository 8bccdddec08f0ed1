"""Fields built from geometry: signed distance functions and meshes (for tests and detector studies).

Density follows a smoothed occupancy of the signed distance ``s`` (negative inside):
``σ = σ_max · sigmoid(−s / shell)``, so the surface sits where σ = σ_max / 2 and
``shell`` (world units) sets the width of the soft transition.  The logistic
has exponential tails outside the surface, so a ray terminates (optical depth
~1) a little outside it, by about ``shell · ln(σ_max · shell)``.
``profile="ramp"`` gives ``σ = σ_max · clip(−s / shell, 0, 1)`` instead: zero
outside, rising linearly to σ_max over ``shell`` inside (no tail, so the
rendered depth of an opaque ramp lies within a fraction of a voxel of the
surface; its gradient is exact for trilinear lookups inside the ramp).
"""
from __future__ import annotations

import numpy as np

from .grid import Field


PROFILES = ("logistic", "ramp")


def density_from_sdf(sdf: np.ndarray, sigma_max: float, shell: float,
                     profile: str = "logistic") -> np.ndarray:
    """σ from signed distances (negative inside): a logistic shell of width ``shell``, or a ramp."""
    if sigma_max <= 0:
        raise ValueError(f"sigma_max: must be > 0, got {sigma_max}")
    if shell <= 0:
        raise ValueError(f"shell: must be > 0, got {shell}")
    if profile not in PROFILES:
        raise ValueError(f"profile: expected one of {', '.join(PROFILES)}, got {profile!r}")
    if profile == "ramp":
        return (sigma_max * np.clip(-np.asarray(sdf, dtype=np.float64) / shell, 0.0, 1.0)).astype(np.float32)
    x = np.clip(-np.asarray(sdf, dtype=np.float64) / shell, -60.0, 60.0)
    return (sigma_max / (1.0 + np.exp(-x))).astype(np.float32)


def field_from_sdf(sdf_fn, bbox_min=(-1.0, -1.0, -1.0), bbox_max=(1.0, 1.0, 1.0), res: int = 64,
                   sigma_max: float = 200.0, shell: float | None = None, albedo=(0.8, 0.8, 0.8),
                   roughness: float | None = None, profile: str = "logistic") -> Field:
    """A :class:`Field` sampling ``sdf_fn(points (..., 3)) -> distances (...)`` at voxel centres.

    Parameters
    ----------
    sdf_fn : callable
        Signed distance (negative inside), vectorised over numpy points.
    res : int
        Voxels per axis.
    sigma_max : float
        Density deep inside.
    shell : float, optional
        Width of the soft shell; defaults to half a voxel (logistic) or two
        voxels (ramp).
    albedo : (3,) or callable
        Constant RGB albedo, or a function of points returning (..., 3).
    roughness : float, optional
        Constant roughness; ``None`` for a diffuse field.
    profile : {"logistic", "ramp"}
        Density profile across the surface (see the module docstring).
    """
    if int(res) < 2:
        raise ValueError(f"res: must be >= 2, got {res}")
    f = Field(bbox_min, bbox_max, np.zeros((res, res, res), np.float32))
    x = f.voxel_centers()
    default_shell = (2.0 if profile == "ramp" else 0.5) * float(np.min(f.voxel_size))
    shell = float(shell) if shell is not None else default_shell
    f.sigma = density_from_sdf(sdf_fn(x), sigma_max, shell, profile)
    a = albedo(x) if callable(albedo) else np.broadcast_to(np.asarray(albedo, np.float32), x.shape)
    f.albedo = np.ascontiguousarray(a, dtype=np.float32)
    if roughness is not None:
        f.roughness = np.full(f.sigma.shape, float(roughness), np.float32)
    f.invalidate()
    return f


def sphere_sdf(center=(0.0, 0.0, 0.0), radius: float = 0.6):
    """Signed distance function of a sphere."""
    c = np.asarray(center, dtype=np.float64)
    return lambda p: np.linalg.norm(p - c, axis=-1) - radius


# --- meshes ---------------------------------------------------------------------------------
def _load_mesh_scene(mesh, normalize: bool):
    """A Mitsuba scene holding ``mesh`` (OBJ/PLY path or ``mi.Mesh``), optionally normalised to [-1, 1]^3."""
    import mitsuba as mi
    from pathlib import Path

    if isinstance(mesh, (str, Path)):
        path = Path(mesh)
        if not path.is_file():
            raise FileNotFoundError(f"mesh: no such file: {path}")
        kind = {".obj": "obj", ".ply": "ply", ".serialized": "serialized"}.get(path.suffix.lower())
        if kind is None:
            raise ValueError(f"mesh: unsupported file type {path.suffix!r} (use .obj or .ply): {path}")
        shape = mi.load_dict({"type": kind, "filename": str(path), "face_normals": True})
        if normalize:
            shape = mi.load_dict({"type": kind, "filename": str(path), "face_normals": True,
                                  "to_world": normalizing_transform(shape)})
    elif isinstance(mesh, mi.Scene):
        return mesh, None
    elif isinstance(mesh, mi.Mesh):
        shape = mesh
    else:
        raise ValueError(f"mesh: expected a file path, mi.Mesh or mi.Scene, got {type(mesh).__name__}")
    return mi.load_dict({"type": "scene", "shape": shape}), shape


def normalizing_transform(shape, half_extent: float = 1.0):
    """``mi.ScalarTransform4f`` centring ``shape``'s bounding box and scaling its longest side to ``2·half_extent``.

    This is the scene convention of npr-mi (objects fit in [-1, 1]^3, longest side 2, centred).
    """
    import mitsuba as mi

    bb = shape.bbox()
    lo, hi = np.array(bb.min, dtype=np.float64), np.array(bb.max, dtype=np.float64)
    ext = float(np.max(hi - lo))
    if not np.isfinite(ext) or ext <= 0:
        raise ValueError("mesh: degenerate bounding box")
    s = 2.0 * half_extent / ext
    c = 0.5 * (lo + hi)
    return mi.ScalarTransform4f().scale(s) @ mi.ScalarTransform4f().translate((-c).tolist())


def _axis_crossings(scene, origins: np.ndarray, axis: int, t_max: float, max_hits: int):
    """Distances of all surface crossings along rays ``origins + t·e_axis`` (rows, padded with +inf)."""
    import drjit as dr
    import mitsuba as mi

    n = origins.shape[0]
    d = np.zeros(3)
    d[axis] = 1.0
    from ..jit import upload

    o = upload(origins, mi.Point3f)
    active = mi.Bool(True) | dr.zeros(mi.Bool, n)
    hits = []
    t_acc = dr.zeros(mi.Float, n)
    for _ in range(max_hits):
        ray = mi.Ray3f(o + mi.Vector3f(*d.tolist()) * t_acc, mi.Vector3f(*d.tolist()))
        ray.maxt = dr.fmax(t_max - t_acc, 0.0)
        si = scene.ray_intersect(ray, active=active)
        hit = active & si.is_valid()
        t_new = dr.select(hit, t_acc + si.t, dr.inf)
        # step past the surface by a relative epsilon to avoid re-hitting it
        t_acc = dr.select(hit, t_new + 1e-5 * (1.0 + dr.abs(t_new)), t_acc)
        active = hit
        dr.eval(t_new, t_acc, active)
        hits.append(t_new.numpy())
        if not dr.any(active):
            break
    return np.stack(hits, axis=1)


def field_from_mesh(mesh, bbox_min=(-1.1, -1.1, -1.1), bbox_max=(1.1, 1.1, 1.1), res: int = 128,
                    sigma_max: float = 200.0, shell: float | None = None, normalize: bool = True,
                    albedo=(0.8, 0.8, 0.8), max_hits: int = 64) -> Field:
    """Voxelise a closed triangle mesh into a density field: dense inside, with a soft shell.

    Inside/outside comes from ray parity along the three grid axes (majority vote, robust to
    small holes).  The signed distance near the surface combines the exact distances to the
    nearest crossing along each axis, ``1/s² = Σ_a 1/s_a²`` (exact for a locally planar
    surface), so the shell is resolved below the voxel size; σ then follows
    :func:`density_from_sdf`.

    Parameters
    ----------
    mesh : str, pathlib.Path, mi.Mesh or mi.Scene
        An OBJ/PLY file, a loaded Mitsuba mesh, or a whole scene (all its shapes), in world space.
    bbox_min, bbox_max : (3,) floats
        The box of the field (world units); keep a margin around the object for the shell.
    res : int
        Voxels per axis (>= 2).
    sigma_max : float
        Density deep inside (per world unit).
    shell : float, optional
        Width of the soft shell (world units); defaults to half a voxel.
    normalize : bool
        For a mesh file, centre it and scale its longest side to 2 first (the npr-mi scene
        convention, see :func:`normalizing_transform`); meshes and scenes are used as they are.
    albedo : (3,) floats
        Constant linear RGB albedo.
    max_hits : int
        Most surface crossings followed along one grid line.

    Returns
    -------
    Field
        ``meta`` records the source and parameters.
    """
    res = int(res)
    if res < 2:
        raise ValueError(f"res: must be >= 2, got {res}")
    if sigma_max <= 0:
        raise ValueError(f"sigma_max: must be > 0, got {sigma_max}")
    scene, _ = _load_mesh_scene(mesh, normalize)
    f = Field(bbox_min, bbox_max, np.zeros((res, res, res), np.float32))
    vs = f.voxel_size
    shell = float(shell) if shell is not None else 0.5 * float(np.min(vs))
    if shell <= 0:
        raise ValueError(f"shell: must be > 0, got {shell}")
    centers = f.voxel_centers()  # (Z, Y, X, 3)
    lo, hi = f.bbox_min, f.bbox_max
    span = float(np.max(hi - lo)) * 1.01 + 1.0
    inside_votes = np.zeros((res, res, res), np.int8)
    inv_d2 = np.zeros((res, res, res), np.float64)
    # grid index axis (in [z, y, x] storage) matching world axis a
    store_axis = {0: 2, 1: 1, 2: 0}
    for a in range(3):
        sa = store_axis[a]
        # one ray per grid line along world axis a, starting outside the box
        line_pts = np.moveaxis(centers, sa, -2)[..., 0, :].reshape(-1, 3).copy()
        start = lo[a] - 0.5 - 1e-3 * span
        line_pts[:, a] = start
        hits = _axis_crossings(scene, line_pts, a, span + 1.0, max_hits)  # (L, K) distances from start
        coords = np.moveaxis(centers, sa, -2)[..., a].reshape(line_pts.shape[0], -1) - start  # (L, res)
        finite = np.isfinite(hits)
        count_before = (finite[:, None, :] & (hits[:, None, :] < coords[:, :, None])).sum(-1)
        inside = (count_before % 2) == 1
        dist = np.min(np.abs(hits[:, None, :] - coords[:, :, None]), axis=-1)  # inf when no crossing
        with np.errstate(divide="ignore"):
            contrib = np.where(np.isfinite(dist), 1.0 / np.maximum(dist, 1e-9) ** 2, 0.0)
        shape_moved = np.moveaxis(centers, sa, -2).shape[:-1]
        inside_votes += np.moveaxis(inside.reshape(shape_moved), -1, sa).astype(np.int8)
        inv_d2 += np.moveaxis(contrib.reshape(shape_moved), -1, sa)
    inside = inside_votes >= 2
    with np.errstate(divide="ignore"):
        dist = np.where(inv_d2 > 0, 1.0 / np.sqrt(inv_d2), np.inf)
    # far from any crossing the estimate is only a bound; beyond ~60 shells σ saturates anyway
    dist = np.minimum(dist, 60.0 * shell)
    sdf = np.where(inside, -dist, dist)
    f.sigma = density_from_sdf(sdf, sigma_max, shell)
    f.albedo = np.ascontiguousarray(np.broadcast_to(np.asarray(albedo, np.float32), centers.shape))
    f.meta = {"source": str(mesh) if not hasattr(mesh, "id") else str(mesh.id()), "kind": "mesh_voxelized",
              "res": res, "sigma_max": float(sigma_max), "shell": shell, "normalize": bool(normalize)}
    f.invalidate()
    return f
