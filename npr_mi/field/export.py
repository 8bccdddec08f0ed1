"""Mesh export: marching cubes on the density grid, vertex colours from the albedo grid."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..utils import atomic_path
from .grid import Field


#: File name extensions :func:`export_mesh` writes (the format follows the extension).
MESH_FORMATS = (".ply", ".obj", ".glb", ".off", ".stl")


def auto_level(sigma: np.ndarray, voxel_size=None, fitted: bool = False) -> float:
    """The iso-level used by ``level="auto"``.

    Parameters
    ----------
    sigma : (Z, Y, X) array
        Density grid.
    voxel_size : float or (3,) array, optional
        Voxel side(s) in world units; needed when ``fitted`` is true.
    fitted : bool
        The field was fitted to images (its file carries a fit config) rather
        than made from a surface.

    Returns
    -------
    float
        ``σ̂ / 2`` with ``σ̂`` the 99th percentile of σ for a field made from a
        surface; ``min(σ̂ / 2, λ_sil)`` for a fitted field.

    Notes
    -----
    *Surface-made fields* (:func:`npr_mi.field.voxelize.field_from_sdf`)
    saturate inside the object, so half the interior density marks the middle
    of the transition shell (the surface of a logistic shell, see
    :func:`npr_mi.field.voxelize.density_from_sdf`).  The percentile ignores
    isolated outlier voxels.

    *Fitted fields* do not saturate: σ ramps up over a few voxels behind the
    surface, and their half-interior level lies several voxels inside the
    object.  What pins their geometry is the silhouettes of the masks they
    were fitted to, i.e. rays grazing the surface must gather opacity ½.  Let
    the iso-surface ``σ = λ`` have radius of curvature ``R`` and σ fall from
    ``λ`` to 0 over the one voxel ``h`` outside it (trilinear interpolation).
    A ray tangent to the iso-surface crosses that shell along a chord
    ``|x| < √(2Rh)`` where σ = λ(1 − x²/(2Rh)), so its optical depth is
    ``τ = (4/3) λ √(2Rh)``.  Setting ``τ = ln 2`` gives the silhouette level

    ``λ_sil = 3 ln 2 / (4 √(2 R h))``

    with ``h`` the smallest voxel side and ``R`` the radius of the sphere of
    the same volume as the region ``σ > σ̂ / 2`` (a global size, used because
    λ depends on it only as ``R^-½``).  Marching cubes at ``λ_sil`` then puts
    the mesh where the fitted field's silhouettes put the surface.

    *Scale.*  No box size is assumed: both levels are world densities that
    follow the field — a scene scaled by ``s`` (σ scaled by ``1/s``, see
    :mod:`npr_mi.field.units`) has ``σ̂`` and ``λ_sil ∝ (R h)^-½`` both scaled
    by ``1/s``, so the same voxels lie above the level and the mesh is the
    same mesh scaled by ``s``.
    """
    s = np.nan_to_num(np.asarray(sigma, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    s = np.clip(s, 0.0, None)
    hi = float(np.percentile(s, 99.0))
    if hi <= 0.0:
        raise ValueError("level: the density grid is empty (all σ <= 0); give an explicit --level")
    half = 0.5 * hi
    if not fitted:
        return half
    if voxel_size is None:
        raise ValueError("voxel_size: needed for the level of a fitted field")
    vs = np.broadcast_to(np.asarray(voxel_size, dtype=np.float64), (3,))
    if not np.all(np.isfinite(vs)) or not np.all(vs > 0):
        raise ValueError(f"voxel_size: must be finite and > 0, got {vs.tolist()}")
    volume = float(np.count_nonzero(s > half)) * float(np.prod(vs))
    radius = max((3.0 * volume / (4.0 * np.pi)) ** (1.0 / 3.0), float(vs.min()))
    sil = 3.0 * np.log(2.0) / (4.0 * np.sqrt(2.0 * radius * float(vs.min())))
    return float(min(half, sil))


def is_fitted(field: Field) -> bool:
    """True for a field fitted to images (its meta holds the fit config)."""
    return bool(field.meta.get("fit_config"))


def field_mesh(field: Field, level: float | str = "auto") -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Extract the iso-surface ``σ = level`` of a field.

    Parameters
    ----------
    field : Field
    level : float or "auto"
        Density iso-level (world-unit density); ``"auto"`` uses :func:`auto_level`
        (the silhouette level for a fitted field, half the interior density otherwise).

    Returns
    -------
    vertices : (V, 3) float64 array
        World-space positions.
    faces : (F, 3) int array
        Triangles, counter-clockwise seen from outside (normals point to lower σ).
    colors : (V, 3) float32 array
        Linear albedo at the vertices.
    level : float
        The iso-level used.
    """
    from skimage.measure import marching_cubes

    # the finest lattice: the band's where the field has one
    sigma = np.nan_to_num(field.lattice_sigma().astype(np.float64), nan=0.0, posinf=np.finfo(np.float32).max)
    lvl = auto_level(sigma, field.lattice_voxel_size, fitted=is_fitted(field)) if level == "auto" else float(level)
    if not np.isfinite(lvl) or lvl <= 0:
        raise ValueError(f"level: must be 'auto' or a positive density, got {level!r}")
    if not (sigma.min() < lvl < sigma.max()) and not (sigma.max() > lvl):
        raise ValueError(f"level: {lvl:g} is outside the density range "
                         f"[{sigma.min():g}, {sigma.max():g}]: the surface would be empty")
    # pad with empty space so surfaces touching the box are closed
    padded = np.pad(sigma, 1, mode="constant", constant_values=0.0)
    verts_zyx, faces, _, _ = marching_cubes(padded, level=lvl, allow_degenerate=False)
    idx_xyz = verts_zyx[:, ::-1] - 1.0  # back to unpadded voxel indices, (x, y, z)
    verts = field.bbox_min + (idx_xyz + 0.5) * field.lattice_voxel_size
    # gradient_direction="descent" (skimage's default) orients faces outwards, towards lower σ
    faces = faces.astype(np.int64)
    colors = _albedo_at(field, verts)
    return verts, faces, colors, lvl


def _albedo_at(field: Field, pts: np.ndarray) -> np.ndarray:
    import drjit as dr
    import mitsuba as mi

    if field.albedo is None or len(pts) == 0:
        return np.full((len(pts), 3), 0.8, np.float32)
    from ..jit import upload

    p = upload(pts, mi.Point3f)
    c = field.eval_albedo(p)
    dr.eval(c)
    return np.stack([np.asarray(c[i]) for i in range(3)], axis=-1).astype(np.float32)


def export_mesh(field: Field, path, level: float | str = "auto") -> dict:
    """Write the field's iso-surface as a PLY (or OBJ/GLB, by extension) with sRGB vertex colours.

    Written atomically.  Returns a summary ``{"vertices", "faces", "level", "path"}``.

    Raises
    ------
    ValueError
        An unsupported extension, ``path`` a folder or in a location that
        cannot be written (checked before the surface is extracted), or a
        level outside the density range; the message names the file or argument.
    """
    import trimesh

    from npr_mi.images import to_uint8

    from ..utils import check_output

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in MESH_FORMATS:
        raise ValueError(f"{path}: unsupported mesh format {ext!r} (use {', '.join(MESH_FORMATS)})")
    check_output(path, "mesh")  # a folder in the way, or a location that cannot be written: before the work
    v, f, c, lvl = field_mesh(field, level)
    rgba = np.concatenate([to_uint8(c), np.full((len(v), 1), 255, np.uint8)], axis=1)
    mesh = trimesh.Trimesh(vertices=v, faces=f, vertex_colors=rgba, process=False)
    with atomic_path(path) as tmp:
        mesh.export(str(tmp), file_type=ext[1:])
    return {"vertices": int(len(v)), "faces": int(len(f)), "level": float(lvl), "path": str(path)}
