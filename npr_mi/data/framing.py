"""Camera distance that frames a scene: the object fills a given share of the picture.

The dataset cameras look at the centre of the scene's box from directions on a
sphere (train) and an orbit (test).  How far away they stand decides how much
of each picture the object covers.  :func:`framing_distance` picks the
distance from the geometry itself: the median over the cameras of the
object's extent (the larger of its width and height, as a share of the
picture's) equals ``fill``, and no camera sees a point of the object outside
``reach`` of the picture's half-size (nothing is cut at the border).

The object is represented by points on its surface (:func:`scene_points`: mesh
vertices, ellipsoids for Mitsuba's analytic spheres, box corners for other
shapes).  With a view direction ``d`` (from the target to the camera) and the
camera's rotation ``R``, a point ``p`` lies at ``q = Rᵀ (p - t)`` in the frame
of a camera at distance 1 shifted along ``d``; at distance ``D`` its picture
coordinates are ``q_x / ((D - q_z) tan(fov_x/2))`` and the same for ``y``, so
one set of ``q`` serves every distance of the bisection.
"""
from __future__ import annotations

import numpy as np

__all__ = ["framing_distance", "scene_points", "view_fill"]

MAX_POINTS = 4096


def scene_points(scene, max_points: int = MAX_POINTS) -> np.ndarray:
    """Points on the surfaces of a Mitsuba scene's shapes, ``(N, 3)`` float64.

    Mesh vertices (an evenly strided subset when there are more than
    ``max_points``), points on the ellipsoid inscribed in the box of an
    analytic ``sphere``, and the eight box corners of any other shape.
    """
    import mitsuba as mi

    pts = []
    for shape in scene.shapes():
        if isinstance(shape, mi.Mesh) and shape.vertex_count() > 0:
            try:
                v = mi.traverse(shape)["vertex_positions"]
            except KeyError:  # a mesh-backed shape (rectangle, cube...) without its buffers exposed
                v = None
            if v is not None:
                pts.append(np.asarray(v, dtype=np.float64).reshape(-1, 3))
                continue
        b = shape.bbox()
        lo, hi = np.asarray(b.min, np.float64), np.asarray(b.max, np.float64)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            continue
        c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
        if hasattr(mi, "ShapeType") and shape.shape_type() == mi.ShapeType.Sphere:
            u = _fibonacci(512)
            pts.append(c + u * r)
        else:
            corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float64)
            pts.append(lo + corners * (hi - lo))
    if not pts:
        raise ValueError("scene: no shape with a finite extent to frame")
    p = np.concatenate(pts)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) > max_points:
        p = p[np.linspace(0, len(p) - 1, max_points).round().astype(np.int64)]
    return p


def _fibonacci(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def _camera_frames(points, rotations, target) -> np.ndarray:
    """``q = Rᵀ (p - t)`` for every rotation: (V, N, 3)."""
    p = np.asarray(points, np.float64).reshape(-1, 3) - np.asarray(target, np.float64).reshape(1, 3)
    R = np.asarray(rotations, np.float64).reshape(-1, 3, 3)
    return np.einsum("nk,vkj->vnj", p, R)


def _extent_and_reach(q, distance, tan_x, tan_y):
    z = distance - q[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = q[..., 0] / (z * tan_x)
        y = q[..., 1] / (z * tan_y)
    behind = np.any(z <= 1e-9 * max(distance, 1e-30), axis=1)
    extent = np.maximum(np.ptp(x, axis=1), np.ptp(y, axis=1)) / 2.0
    reach = np.maximum(np.max(np.abs(x), axis=1), np.max(np.abs(y), axis=1))
    extent[behind] = np.inf
    reach[behind] = np.inf
    return extent, reach


def view_fill(points, camera) -> tuple[float, float]:
    """Extent (the larger of width and height, as a share of the picture) and reach
    (largest ``|x|, |y|`` in units of the picture's half-size) of ``points`` seen
    from ``camera`` (a :class:`~npr_mi.data.cameras.Camera` looking at anything)."""
    px, _ = camera.project(points)
    if not np.all(np.isfinite(px)):
        return float("inf"), float("inf")
    x = (px[:, 0] - camera.cx) / (camera.width / 2.0)
    y = (px[:, 1] - camera.cy) / (camera.height / 2.0)
    return float(max(np.ptp(x), np.ptp(y)) / 2.0), float(max(np.max(np.abs(x)), np.max(np.abs(y))))


def framing_distance(points, rotations, target, fov_x: float, aspect: float = 1.0, fill: float = 0.7,
                     reach: float = 0.95) -> float:
    """Camera distance at which ``points`` fill ``fill`` of the picture.

    Parameters
    ----------
    points : (N, 3) array_like
        Points on the object's surface (:func:`scene_points`).
    rotations : (V, 3, 3) array_like
        Camera-to-world rotations of the cameras (OpenGL convention: the
        camera looks along its -z), all aimed at ``target``.
    target : (3,) array_like
        The point the cameras look at.
    fov_x : float
        Horizontal field of view in radians, in (0, π).
    aspect : float
        Picture width over height (> 0).
    fill : float
        Median share of the picture the object's extent covers, in (0, 1).
    reach : float
        No point of the object comes nearer to the border than this share of
        the picture's half-size, in (0, 1]; wins over ``fill`` where they disagree.

    Returns
    -------
    float
        The distance from ``target``, in the points' units.

    Raises
    ------
    ValueError
        Invalid arguments, or points that all coincide with the target.
    """
    fill, reach, fov_x, aspect = float(fill), float(reach), float(fov_x), float(aspect)
    if not 0.0 < fill < 1.0:
        raise ValueError(f"fill: must lie in (0, 1), got {fill}")
    if not 0.0 < reach <= 1.0:
        raise ValueError(f"reach: must lie in (0, 1], got {reach}")
    if not 0.0 < fov_x < np.pi:
        raise ValueError(f"fov_x: must lie in (0, pi), got {fov_x}")
    if not (np.isfinite(aspect) and aspect > 0):
        raise ValueError(f"aspect: must be finite and > 0, got {aspect}")
    q = _camera_frames(points, rotations, target)
    r_max = float(np.max(np.linalg.norm(q, axis=-1))) if q.size else 0.0
    if not (np.isfinite(r_max) and r_max > 0):
        raise ValueError("points: nothing to frame (every point lies at the target)")
    tan_x = np.tan(0.5 * fov_x)
    tan_y = tan_x / aspect

    def bisect(too_close) -> float:
        lo, hi = r_max * (1.0 + 1e-6), 2.0 * r_max
        while too_close(hi):  # grow until far enough
            lo, hi = hi, 2.0 * hi
        for _ in range(32):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if too_close(mid) else (lo, mid)
        return hi

    d_fill = bisect(lambda D: np.median(_extent_and_reach(q, D, tan_x, tan_y)[0]) > fill)
    d_safe = bisect(lambda D: np.max(_extent_and_reach(q, D, tan_x, tan_y)[1]) > reach)
    return float(max(d_fill, d_safe))
