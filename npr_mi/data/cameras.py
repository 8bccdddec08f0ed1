"""Pinhole cameras in the NeRF/Blender convention and their Mitsuba sensors.

Convention (datasets and this module): ``c2w`` is the 4×4 camera-to-world
matrix of the Blender/OpenGL camera — the camera looks down its −z axis, +y is
up and +x is right on the image.  Image pixel ``(row, col)`` covers
``[col, col+1) × [row, row+1)`` with rows growing downwards; pixel centres sit
at half-integers.  Depth is the distance along the (unit) ray, not z.

Mitsuba's perspective camera looks down +z with +x to the *left* of the image,
so its ``to_world`` is ``c2w @ diag(-1, 1, -1, 1)``; that conversion lives
here and nowhere else.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_GL_TO_MI = np.diag([-1.0, 1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    Parameters
    ----------
    c2w : (4, 4) array
        Camera-to-world matrix, Blender/OpenGL convention.
    width, height : int
        Image size in pixels.
    fov_x : float
        Horizontal field of view in radians (NeRF's ``camera_angle_x``); it
        sets the horizontal focal length ``fx = width / (2 tan(fov_x / 2))``.
    fy : float, optional
        Vertical focal length in pixels; default ``fx`` (square pixels).
    cx, cy : float, optional
        Principal point in pixels (x right, y down from the top-left image
        corner); default the image centre ``(width / 2, height / 2)``.
    """

    c2w: np.ndarray
    width: int
    height: int
    fov_x: float
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None

    def __post_init__(self):
        c2w = np.asarray(self.c2w, dtype=np.float64)
        if c2w.shape != (4, 4) or not np.all(np.isfinite(c2w)):
            raise ValueError(f"c2w: expected a finite 4x4 matrix, got shape {c2w.shape}")
        if int(self.width) < 1 or int(self.height) < 1:
            raise ValueError(f"width/height: must be >= 1, got {self.width}x{self.height}")
        if not (0.0 < float(self.fov_x) < np.pi):
            raise ValueError(f"fov_x: must lie in (0, pi) radians, got {self.fov_x}")
        object.__setattr__(self, "c2w", c2w)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "fov_x", float(self.fov_x))
        defaults = {"fy": self.focal, "cx": 0.5 * self.width, "cy": 0.5 * self.height}
        for name, default in defaults.items():
            v = getattr(self, name)
            v = default if v is None else float(v)
            if not np.isfinite(v) or (name == "fy" and v <= 0):
                raise ValueError(f"{name}: must be finite{' and > 0' if name == 'fy' else ''}, got {v}")
            object.__setattr__(self, name, v)

    @classmethod
    def from_intrinsics(cls, c2w, width: int, height: int, fx: float, fy: float | None = None,
                        cx: float | None = None, cy: float | None = None) -> "Camera":
        """A camera from focal lengths and principal point in pixels (nerfstudio/OpenCV intrinsics)."""
        fx = float(fx)
        if not np.isfinite(fx) or fx <= 0:
            raise ValueError(f"fx: must be finite and > 0, got {fx}")
        return cls(c2w, width, height, 2.0 * np.arctan(0.5 * int(width) / fx), fy, cx, cy)

    @property
    def centred(self) -> bool:
        """Square pixels and the principal point at the image centre."""
        return (abs(self.fy - self.focal) <= 1e-9 * self.focal and abs(self.cx - 0.5 * self.width) <= 1e-9
                and abs(self.cy - 0.5 * self.height) <= 1e-9)

    # --- intrinsics -----------------------------------------------------
    @property
    def focal(self) -> float:
        """Horizontal focal length ``fx`` in pixels."""
        return 0.5 * self.width / np.tan(0.5 * self.fov_x)

    @property
    def fx(self) -> float:
        """Horizontal focal length in pixels (same as :attr:`focal`)."""
        return self.focal

    @property
    def K(self) -> np.ndarray:
        """3×3 intrinsic matrix mapping camera (x right, y down, z forward) to pixels."""
        return np.array([[self.focal, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def origin(self) -> np.ndarray:
        return self.c2w[:3, 3].copy()

    @property
    def forward(self) -> np.ndarray:
        return -self.c2w[:3, 2] / np.linalg.norm(self.c2w[:3, 2])

    def with_resolution(self, width: int, height: int | None = None) -> "Camera":
        """The same camera with another image size (same horizontal fov; focal lengths and
        principal point scaled with the image)."""
        height = height if height is not None else round(width * self.height / self.width)
        sx, sy = width / self.width, height / self.height
        return Camera(self.c2w, width, height, self.fov_x, self.fy * sx, self.cx * sx, self.cy * sy)

    # --- rays and projection ------------------------------------------
    def pixel_directions(self, px: np.ndarray) -> np.ndarray:
        """Unit world-space directions through continuous pixel positions ``px`` (..., 2) = (x, y)."""
        px = np.asarray(px, dtype=np.float64)
        d_cam = np.stack(
            [(px[..., 0] - self.cx) / self.focal, -(px[..., 1] - self.cy) / self.fy,
             -np.ones(px.shape[:-1])], axis=-1)
        d = d_cam @ self.c2w[:3, :3].T
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Origins and unit directions through every pixel centre, each (H, W, 3)."""
        ys, xs = np.meshgrid(np.arange(self.height) + 0.5, np.arange(self.width) + 0.5, indexing="ij")
        d = self.pixel_directions(np.stack([xs, ys], axis=-1))
        o = np.broadcast_to(self.origin, d.shape).copy()
        return o, d

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points (N, 3) to continuous pixel positions (N, 2) = (x, y).

        Returns the pixel positions and the depth (distance from the camera
        centre, the dataset's depth convention).  Points behind the camera get
        NaN pixel positions.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        w2c = np.linalg.inv(self.c2w)
        pc = p @ w2c[:3, :3].T + w2c[:3, 3]
        z = -pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = self.focal * pc[:, 0] / z + self.cx
            y = -self.fy * pc[:, 1] / z + self.cy
        bad = z <= 1e-12
        x[bad] = np.nan
        y[bad] = np.nan
        return np.stack([x, y], axis=-1), np.linalg.norm(pc, axis=-1)

    # --- Mitsuba ---------------------------------------------------------
    def mitsuba_to_world(self):
        """``mi.ScalarTransform4f`` for Mitsuba's perspective sensor."""
        import mitsuba as mi

        return mi.ScalarTransform4f((self.c2w @ _GL_TO_MI).tolist())

    def sensor_dict(self, spp: int = 1, film: dict | None = None, sampler: str = "independent",
                    seed: int = 0, pixel_format: str = "rgba", rfilter: str = "box") -> dict:
        """A ``mi.load_dict`` description of the Mitsuba sensor of this camera."""
        film_d = {"type": "hdrfilm", "width": self.width, "height": self.height,
                  "pixel_format": pixel_format, "rfilter": {"type": rfilter}}
        if film:
            film_d.update(film)
        if abs(self.fy - self.focal) > 1e-6 * self.focal:
            raise ValueError(f"camera: fx {self.focal:.6g} != fy {self.fy:.6g}; Mitsuba's perspective "
                             "sensor has square pixels")
        d = {
            "type": "perspective",
            "fov": float(np.degrees(self.fov_x)),
            "fov_axis": "x",
            "near_clip": 1e-3,
            "far_clip": 1e4,
            "to_world": self.mitsuba_to_world(),
            "film": film_d,
            "sampler": {"type": sampler, "sample_count": int(spp), "seed": int(seed)},
        }
        if not self.centred:
            # Mitsuba's offsets are in film widths / heights and of the opposite sign to the
            # principal point's shift (checked against pixel_directions in the tests)
            d["principal_point_offset_x"] = float((0.5 * self.width - self.cx) / self.width)
            d["principal_point_offset_y"] = float((0.5 * self.height - self.cy) / self.height)
        return d

    def sensor(self, **kw):
        """A loaded ``mi.Sensor`` (see :meth:`sensor_dict`)."""
        import mitsuba as mi

        return mi.load_dict(self.sensor_dict(**kw))


def look_at(origin, target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Camera-to-world matrix (OpenGL convention) of a camera at ``origin`` looking at ``target``.

    Falls back to another up vector when ``up`` is parallel to the view direction.
    """
    o = np.asarray(origin, dtype=np.float64)
    fwd = np.asarray(target, dtype=np.float64) - o
    n = np.linalg.norm(fwd)
    if n < 1e-12:
        raise ValueError("look_at: origin and target coincide")
    fwd /= n
    up = np.asarray(up, dtype=np.float64)
    right = np.cross(fwd, up)
    if np.linalg.norm(right) < 1e-6:
        right = np.cross(fwd, [0.0, 0.0, 1.0] if abs(fwd[2]) < 0.9 else [1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    true_up = np.cross(right, fwd)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, -fwd, o
    return m


def sphere_cameras(n: int, radius: float, fov_x: float, res: int, seed: int = 0,
                   target=(0.0, 0.0, 0.0)) -> list[Camera]:
    """``n`` cameras spread evenly over a sphere (Fibonacci lattice, seeded random rotation)."""
    if n < 1:
        raise ValueError(f"views: must be >= 1, got {n}")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius: must be finite and > 0, got {radius}")
    rng = np.random.default_rng(seed)
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i + rng.uniform(0, 2 * np.pi)
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))
    # lattice axis along world y (up), so poles are above/below the object
    dirs = np.stack([r * np.cos(phi), z, r * np.sin(phi)], axis=-1)
    t = np.asarray(target, dtype=np.float64)
    return [Camera(look_at(t + radius * d, t), res, res, fov_x) for d in dirs]


def orbit_cameras(n: int, radius: float, fov_x: float, res: int, elevation_deg: float = 20.0,
                  start_deg: float = 0.0, target=(0.0, 0.0, 0.0)) -> list[Camera]:
    """``n`` consecutive cameras on a circular orbit around +y at the given elevation."""
    if n < 1:
        raise ValueError(f"test-views: must be >= 1, got {n}")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius: must be finite and > 0, got {radius}")
    el = np.radians(elevation_deg)
    az = np.radians(start_deg) + 2 * np.pi * np.arange(n) / n
    t = np.asarray(target, dtype=np.float64)
    dirs = np.stack([np.cos(el) * np.sin(az), np.full(n, np.sin(el)), np.cos(el) * np.cos(az)], -1)
    return [Camera(look_at(t + radius * d, t), res, res, fov_x) for d in dirs]


def frame_box(bbox_min, bbox_max) -> tuple[np.ndarray, float]:
    """Centre and size of a scene box, the frame of the dataset cameras.

    Returns the box centre and half its largest extent (1 for a scene normalised to
    [-1, 1]³), so that cameras placed at ``size * radius`` around ``centre`` frame a
    scene of any units and offset as they frame a normalised one.

    Raises
    ------
    ValueError
        A box that is not finite or has no extent (its largest extent is 0).
    """
    lo = np.asarray(bbox_min, np.float64).reshape(3)
    hi = np.asarray(bbox_max, np.float64).reshape(3)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
        raise ValueError(f"bbox: expected a finite box with max >= min, got {lo.tolist()} .. {hi.tolist()}")
    size = 0.5 * float(np.max(hi - lo))
    if not size > 0:
        raise ValueError(f"bbox: the box {lo.tolist()} .. {hi.tolist()} has no extent")
    return 0.5 * (lo + hi), size
