"""The browser's camera as an npr-mi :class:`~npr_mi.data.cameras.Camera`, and back.

viser reports a client's camera as a position, an orientation ``wxyz`` (the
rotation of ``P_world = R · p_camera`` in OpenCV's camera frame: +x right, +y
down, +z forward), a *vertical* field of view in radians and the canvas size.
npr-mi cameras are Blender/OpenGL camera-to-world matrices (+x right, +y up,
looking down −z) with a *horizontal* field of view, so the conversion flips the
y and z axes of the rotation and turns the vertical fov into the horizontal one
of the canvas' aspect.  Square pixels and a centred principal point on both
sides.
"""
from __future__ import annotations

import numpy as np

from ..data.cameras import Camera

#: OpenCV camera axes (x right, y down, z forward) → OpenGL ones (x right, y up, z backward).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0])


def quat_to_matrix(wxyz) -> np.ndarray:
    """3×3 rotation matrix of a unit quaternion ``(w, x, y, z)`` (normalised first)."""
    q = np.asarray(wxyz, dtype=np.float64).reshape(4)
    n = np.linalg.norm(q)
    if not (np.all(np.isfinite(q)) and n > 1e-12):
        raise ValueError(f"wxyz: expected a finite non-zero quaternion, got {q.tolist()}")
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def camera_from_viser(position, wxyz, fov_y: float, width: int, height: int) -> Camera:
    """The npr-mi camera of a viser client camera.

    Parameters
    ----------
    position : (3,) float
        Camera centre in world units.
    wxyz : (4,) float
        Orientation (world-from-camera rotation, OpenCV camera axes).
    fov_y : float
        Vertical field of view in radians, in (0, π).
    width, height : int
        Image size in pixels (the canvas' aspect).

    Returns
    -------
    Camera
        Square pixels; horizontal fov ``2·atan(tan(fov_y / 2)·width / height)``.
    """
    p = np.asarray(position, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(p)):
        raise ValueError(f"position: must be finite, got {p.tolist()}")
    fov_y = float(fov_y)
    if not (0.0 < fov_y < np.pi):
        raise ValueError(f"fov: must lie in (0, pi) radians, got {fov_y}")
    w, h = int(width), int(height)
    if w < 1 or h < 1:
        raise ValueError(f"width/height: must be >= 1, got {width}x{height}")
    c2w = np.eye(4)
    c2w[:3, :3] = quat_to_matrix(wxyz) @ _CV_TO_GL
    c2w[:3, 3] = p
    fov_x = 2.0 * np.arctan(np.tan(0.5 * fov_y) * w / h)
    return Camera(c2w, w, h, fov_x)


def viser_pose(camera: Camera, target=None) -> dict:
    """What to assign to a viser client camera so that it shows ``camera``.

    Parameters
    ----------
    camera : Camera
        A centred pinhole camera with square pixels.
    target : (3,) float, optional
        The orbit centre; its distance along the view direction sets the
        look-at point (default: one unit ahead).

    Returns
    -------
    dict
        ``position``, ``look_at``, ``up_direction`` (world, (3,) arrays) and
        ``fov`` (vertical, radians, for the camera's own aspect).
    """
    o = camera.origin
    fwd = camera.forward
    dist = 1.0
    if target is not None:
        dist = float(np.dot(np.asarray(target, np.float64) - o, fwd))
        if not (np.isfinite(dist) and dist > 1e-6):
            dist = float(np.linalg.norm(np.asarray(target, np.float64) - o)) or 1.0
    up = camera.c2w[:3, 1] / np.linalg.norm(camera.c2w[:3, 1])
    fov_y = 2.0 * np.arctan(0.5 * camera.height / camera.fy)
    return {"position": o, "look_at": o + dist * fwd, "up_direction": up, "fov": float(fov_y)}


def snap(camera: Camera, reference: Camera | None, atol: float = 1e-4) -> Camera:
    """``reference`` at ``camera``'s size when both show the same view, else ``camera``.

    A camera sent to the browser comes back through float32 quaternions and
    look-at arithmetic; snapping makes the frame of a dataset camera exactly the
    one ``npr-mi render`` draws for it.  Same view: pose within ``atol`` (world
    units / matrix entries), the same horizontal fov and the same aspect.
    """
    if reference is None:
        return camera
    if camera.width * reference.height != camera.height * reference.width:
        return camera
    if abs(camera.fov_x - reference.fov_x) > atol:
        return camera
    scale = max(1.0, float(np.abs(reference.c2w[:3, 3]).max()))
    if not np.allclose(camera.c2w[:3, :3], reference.c2w[:3, :3], atol=atol):
        return camera
    if not np.allclose(camera.c2w[:3, 3], reference.c2w[:3, 3], atol=atol * scale):
        return camera
    return reference.with_resolution(camera.width, camera.height)
