"""Crease lines from the field itself: the dihedral angle of its normals across the visible surface.

(Above 400 lines on purpose: the definition, its parameters, the one response kernel and the
line extraction it feeds are read together.)

For every pixel whose ray meets the object, the visible surface point is ``p = o + t·d`` (``t`` the
view's depth map, the distance along the ray).  The field's normal ``n₀`` at ``p`` defines a
tangent plane.  For ``K`` screen directions ``s_k`` (0°, 45°, 90°, 135° by default) the tangent
direction that projects onto ``s_k`` is

    ``v_k = normalize(w_k − d·(w_k·n₀)/(d·n₀))``,  ``w_k = s_x·right − s_y·up``

(``right``/``up`` the camera axes; the subtraction moves ``w_k`` along the line of sight into the
tangent plane).  The field's normals are read at ``q± = p ± h·v_k`` and the angle between them,

    ``θ_k = atan2(|n₊ × n₋|, n₊·n₋)``,

is the dihedral angle of the surface across ``p`` in that direction, measured over ``2h``
(``h = offset`` voxels of the field).  The response is ``θ = max_k θ_k``; its direction ``k*``
says which way the crease is crossed.  The sign of ``(n₊ − n₋)·v_k*`` classifies it: positive
where the normals diverge (a convex edge, a *ridge*), negative where they converge (a concave
edge, a *valley*).

Lines are the pixels where ``θ`` is a local maximum across the crease (non-maximum suppression
against the two neighbours along ``s_k*``) and ``θ > crease_angle`` — the definition of the mesh
ground truth (:func:`npr_mi.data.gt_lines.mesh_lines`: an edge whose face normals make more than
``crease_deg``, default 30°) — joined by hysteresis to pixels above ``low·crease_angle``, thinned
to one pixel (``skimage.morphology.thin``), with pieces shorter than ``min_pixels`` dropped.
Pixels within ``outline_margin`` pixels of the background or of a depth discontinuity (an
occluding contour: the silhouettes' business) are left out.

Normal sources: by default (``normals="both"``) the response is the smaller of the angles measured
on the field's normal grid (the gradient of a fit's blurred occupancy, ``offset`` voxels) and on
σ's own cubic gradient (``offset_sigma`` voxels): a crease must show in both, which drops the
speckle either source has on its own on flat faces of a fitted field.  ``offset`` trades the
underestimated angle of creases the field smears over a few voxels against the curvature of
smooth surfaces (a sphere of radius ``R`` gives ``θ ≈ 2h/R``).

Measured (``benchmarks/edges_time_vs_error.py --creases-only``, default-preset fits at 128³, 16 test
views at 256², crease F at 1.5 px against the datasets' ground-truth creases): fandisk F 0.69
(P 0.84, R 0.60; Sobel on the normal map 0.49, Canny 0.36), primitives F 0.69 (P 0.69, R 0.72;
Sobel 0.57, Canny 0.46); flicker along the orbit 0.27 on both (Sobel 0.36 / 0.40, Canny 0.58 /
0.43).  ``offset`` 1 voxel is the best over the two scenes (1.5: 0.70 / 0.59 on 8 views); the grid
alone gives 0.65 / 0.69, σ's cubic gradient alone 0.60 / 0.07.  What limits it is the field:
creases the fit rounds off are not in its normals at all, and where two objects touch, the
concave curve between them is a valley of the field but no crease of either mesh.

Everything the angle needs is computed in one Dr.Jit kernel whose camera, offset and depth map
enter as opaque data (no recompilation for a new view, offset or threshold; ``crease_angle`` and
the thresholds act on the angle map afterwards, in numpy).  The kernel is a frozen function
(:func:`drjit.freeze`, kept per field and normal source), so a new view replays it without
tracing; it runs one lane per object pixel only.  With ``normals="both"``, :func:`field_creases`
called with ``full_angle=False`` (as the line drawing does) measures σ's angle only where the
grid's exceeds ``low · crease_angle``: the same lines, most pixels' second kernel skipped.  The
line extraction works on the object's bounding box.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from npr_mi.field.march import pinhole_ray
from npr_mi.field.normals import NORMAL_MODES, eval_normal_valid, face_forward, resolve_mode, safe_normalize
from npr_mi.jit import Frozen, upload

__all__ = ["CreaseConfig", "CreaseResult", "field_creases", "crease_response", "crease_lines"]

#: Screen directions (x right, y down, in pixels) of the offsets, by ``directions``.
_DIRS = {2: ((1, 0), (0, 1)), 4: ((1, 0), (1, 1), (0, 1), (-1, 1))}

#: Normal sources of the crease detector: the field's (:data:`NORMAL_MODES`) and ``"both"``.
CREASE_NORMALS = ("both",) + tuple(NORMAL_MODES)

#: Ridge (convex edge) and valley (concave edge) labels of :attr:`CreaseResult.kind`.
RIDGE, VALLEY = 1, -1


@dataclass
class CreaseConfig:
    """Parameters of :func:`field_creases` (serialisable with :meth:`to_dict`).

    Attributes
    ----------
    crease_angle : float
        Dihedral angle (degrees, in (0, 180)) above which an edge is a crease; default 30, as the
        ground-truth mesh creases.
    offset : float
        Distance ``h`` of the two normal samples from the surface point, in voxels of the field (> 0).
    low : float
        Hysteresis: line pixels above ``low · crease_angle`` are kept where they connect to one
        above ``crease_angle``; in (0, 1] (1: a single threshold).
    directions : {2, 4}
        Screen directions of the offsets (2: horizontal and vertical; 4: also the diagonals).
    along : int
        Normal samples per side, spread over ``h`` along the crease and averaged (1–5; more
        samples average out the noise of a fitted field's normals at proportional cost).
    normals : {"both", "auto", "gradient", "cubic", "grid"}
        Normal source of the field (see :mod:`npr_mi.field.normals`).  ``"both"``: a crease must
        show in the field's normal grid (samples at ``offset``) *and* in σ's cubic gradient
        (samples at ``offset_sigma``): the response is the smaller of the two angles, which drops
        the noise of either source alone (on a field without a normal grid: the cubic gradient at
        ``offset``).
    offset_sigma : float
        ``normals="both"``: offset of the σ-gradient samples, in voxels (> 0).
    outline_margin : int
        Pixels within this distance of the background or of a depth discontinuity are dropped (>= 0).
        Default 1 (crease F on the default fits of fandisk / primitives / spot: 0.761 / 0.809 /
        0.464 against 0.717 / 0.781 / 0.414 with 2).
    min_pixels : int
        Connected line pieces (8-connected) with fewer pixels are dropped (>= 1).
    """

    crease_angle: float = 30.0
    offset: float = 1.0
    low: float = 0.7
    directions: int = 4
    along: int = 1
    normals: str = "both"
    offset_sigma: float = 1.0
    outline_margin: int = 1
    min_pixels: int = 4

    def validate(self) -> "CreaseConfig":
        ca = _num("crease_angle", self.crease_angle)
        if not (0.0 < ca < 180.0):
            raise ValueError(f"crease_angle: must lie in (0, 180) degrees, got {self.crease_angle}")
        off = _num("offset", self.offset)
        if not off > 0:
            raise ValueError(f"offset: must be a finite value > 0 (voxels), got {self.offset}")
        low = _num("low", self.low)
        if not (0.0 < low <= 1.0):
            raise ValueError(f"low: must lie in (0, 1], got {self.low}")
        if self.directions not in _DIRS:
            raise ValueError(f"directions: expected 2 or 4, got {self.directions!r}")
        al = _int("along", self.along)
        if not (1 <= al <= 5):
            raise ValueError(f"along: must lie in 1..5, got {self.along}")
        self.along = al
        if self.normals not in CREASE_NORMALS:
            raise ValueError(f"normals: expected one of {', '.join(CREASE_NORMALS)}, got {self.normals!r}")
        offs = _num("offset_sigma", self.offset_sigma)
        if not offs > 0:
            raise ValueError(f"offset_sigma: must be a finite value > 0 (voxels), got {self.offset_sigma}")
        self.offset_sigma = offs
        om, mp = _int("outline_margin", self.outline_margin), _int("min_pixels", self.min_pixels)
        if om < 0:
            raise ValueError(f"outline_margin: must be >= 0, got {self.outline_margin}")
        if mp < 1:
            raise ValueError(f"min_pixels: must be >= 1, got {self.min_pixels}")
        self.crease_angle, self.offset, self.low = ca, off, low
        self.outline_margin, self.min_pixels = om, mp
        return self

    def to_dict(self) -> dict:
        return asdict(self)


def _num(name, v) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {v!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name}: must be finite, got {v!r}")
    return x


def _int(name, v) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) and not (isinstance(v, float) and v.is_integer()):
        raise ValueError(f"{name}: expected an integer, got {v!r}")
    return int(v)


@dataclass
class CreaseResult:
    """Output of :func:`field_creases`.

    Attributes
    ----------
    lines : (H, W) bool
        Crease lines, one pixel wide.
    depth : (H, W) float32
        Depth of each line point (distance along the ray, the view's depth); 0 elsewhere.
    kind : (H, W) int8
        :data:`RIDGE` (+1, convex), :data:`VALLEY` (−1, concave) on line pixels, 0 elsewhere.
    angle : (H, W) float32
        The response ``θ`` in degrees on every object pixel (0 on the background).
    config : dict
        The :class:`CreaseConfig` used.
    """

    lines: np.ndarray
    depth: np.ndarray
    kind: np.ndarray
    angle: np.ndarray
    config: dict

    @property
    def ridges(self) -> np.ndarray:
        """(H, W) bool: the convex crease lines."""
        return self.lines & (self.kind == RIDGE)

    @property
    def valleys(self) -> np.ndarray:
        """(H, W) bool: the concave crease lines."""
        return self.lines & (self.kind == VALLEY)


# ----------------------------------------------------------------------------- kernel ---
def _response_kernel(field, camera, depth_flat, h, mode, dirs, along=1, pixels=None):
    """Dr.Jit: per-pixel (angle θ in radians, best direction index, signed divergence).

    ``pixels`` (numpy flat indices): one lane per listed pixel only (the others are background
    or need no response); default every pixel.  The kernel is a frozen function
    (:func:`drjit.freeze`) kept per field and normal source: the camera, ``h`` and the depth map
    are its inputs, so a new view is a replay (no tracing, no compilation).
    """
    t = upload(depth_flat, mi.Float)
    pix = upload(np.arange(t.__len__(), dtype=np.uint32) if pixels is None else pixels, mi.UInt32, np.uint32)
    op = lambda x: dr.opaque(mi.Float, float(x))  # noqa: E731
    R = camera.c2w[:3, :3]
    c = camera.origin
    cam = (mi.Point3f(op(c[0]), op(c[1]), op(c[2])),
           mi.Vector3f(op(R[0, 0]), op(R[1, 0]), op(R[2, 0])), mi.Vector3f(op(R[0, 1]), op(R[1, 1]), op(R[2, 1])),
           mi.Vector3f(op(R[0, 2]), op(R[1, 2]), op(R[2, 2])),
           op(camera.focal), op(camera.fy), op(camera.cx), op(camera.cy), op(1.0 / camera.focal),
           op(1.0 / camera.fy), dr.opaque(mi.UInt32, camera.width), op(camera.width), op(camera.height), op(h))
    fn, texs = _frozen_response(field, mode, tuple(dirs), int(along))
    return fn(t, pix, cam, texs)


_FROZEN: dict = {}
_FROZEN_SIZE = 6


def _frozen_response(field, mode, dirs, along):
    """The frozen response kernel of ``field`` for one normal source (kept for a few fields)."""
    texs = field.textures()
    key = (mi.variant(), id(field), mode, dirs, along) + tuple(id(x) for x in texs)
    hit = _FROZEN.get(key)
    if hit is None:
        def fn(t, pix, cam, texs):  # the field's textures are inputs (their data is read)
            return _response_trace(field, t, pix, cam, mode, dirs, along)

        while len(_FROZEN) >= _FROZEN_SIZE:
            _FROZEN.pop(next(iter(_FROZEN)))
        hit = _FROZEN[key] = (Frozen(fn), texs)  # the textures are held: their ids stay theirs
    return hit


def _response_trace(field, t, pix, cam, mode, dirs, along):
    """The response of the pixels ``pix`` (see :func:`_response_kernel`), traced."""
    org, right, up, back, fx, fy, cx, cy, ifx, ify, Wu, Wf, Hf, h = cam
    # the rays of npr_mi.field.march.camera_rays, for the listed pixels
    row = pix // Wu
    o, d = pinhole_ray(org, right, up, back, cx, cy, ifx, ify, pix - row * Wu, row)
    t_p = dr.gather(mi.Float, t, pix)
    tol = h * 3.0

    def depth_at(x, y):
        """Depth map at continuous pixel positions: bilinear, with the spread of its 4 taps."""
        x0, y0 = dr.floor(x - 0.5), dr.floor(y - 0.5)
        fx_, fy_ = x - 0.5 - x0, y - 0.5 - y0
        inside = (x0 >= 0.0) & (y0 >= 0.0) & (x0 + 1.0 <= Wf - 1.0) & (y0 + 1.0 <= Hf - 1.0)
        ix, iy = mi.UInt32(dr.clip(x0, 0.0, Wf - 2.0)), mi.UInt32(dr.clip(y0, 0.0, Hf - 2.0))
        i00 = iy * Wu + ix
        t00 = dr.gather(mi.Float, t, i00, inside)
        t10 = dr.gather(mi.Float, t, i00 + 1, inside)
        t01 = dr.gather(mi.Float, t, i00 + Wu, inside)
        t11 = dr.gather(mi.Float, t, i00 + Wu + 1, inside)
        lo = dr.minimum(dr.minimum(t00, t10), dr.minimum(t01, t11))
        hi = dr.maximum(dr.maximum(t00, t10), dr.maximum(t01, t11))
        v = dr.lerp(dr.lerp(t00, t10, fx_), dr.lerp(t01, t11, fx_), fy_)
        return v, inside & (lo > 0.0), hi - lo

    def on_surface(q):
        """``q`` moved along its line of sight onto the visible surface, and whether that is valid."""
        rel = q - o
        zc = -dr.dot(rel, back)
        ok = zc > 1e-6
        inv = dr.rcp(dr.select(ok, zc, 1.0))
        x = cx + fx * dr.dot(rel, right) * inv
        y = cy - fy * dr.dot(rel, up) * inv
        tq, okq, spread = depth_at(x, y)
        dist = dr.norm(rel)
        dq, _ = safe_normalize(rel, d)
        ok &= okq & (spread <= tol) & (dr.abs(tq - dist) <= tol)
        return o + dq * tq, ok

    spread = [0.0] if along == 1 else [(j / (along - 1) - 0.5) for j in range(along)]
    fg = t_p > 0.0
    p = o + d * t_p
    n0, ok0 = eval_normal_valid(field, p, -d, fg, mode)
    n0 = face_forward(n0, d)
    dn = dr.dot(d, n0)
    dn = dr.select(dn < 0.0, dr.minimum(dn, -0.05), dr.maximum(dn, 0.05))  # grazing: bounded lift
    zero = dr.zeros_like(t_p)  # (no width literal: the frozen kernel replays at any width)
    best, best_k, best_s = zero, mi.UInt32(zero), zero

    def side(c):
        """Mean normal on one side: ``along`` samples spread along the crease around ``c``."""
        acc, ok = mi.Vector3f(0.0), fg | ~fg
        for j in range(along):
            q, ok_s = on_surface(c + u * (h * spread[j]))
            nq, ok_n = eval_normal_valid(field, q, n0, fg & ok_s, mode)
            acc += face_forward(nq, d)
            ok &= ok_s & ok_n
        m, ok_m = safe_normalize(acc, n0)
        return m, ok & ok_m

    for k, (sx, sy) in enumerate(dirs):
        w = right * float(sx) - up * float(sy)
        v, _ = safe_normalize(w - d * (dr.dot(w, n0) / dn), w)
        u = dr.cross(n0, v)
        n_p, ok_p = side(p + v * h)
        n_m, ok_m = side(p - v * h)
        ang = dr.atan2(dr.norm(dr.cross(n_p, n_m)), dr.dot(n_p, n_m))
        ang = dr.select(fg & ok0 & ok_p & ok_m & dr.isfinite(ang), ang, 0.0)
        take = ang > best
        best = dr.select(take, ang, best)
        best_k = dr.select(take, mi.UInt32(k), best_k)
        best_s = dr.select(take, dr.dot(n_p - n_m, v), best_s)
    return best, best_k, best_s


def crease_response(field, camera, depth, offset: float = 1.0, directions: int = 4,
                    normals: str = "auto", along: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The dihedral-angle response of the field's normals at the visible surface points.

    Parameters
    ----------
    field : npr_mi.field.Field
        The field whose normals are read.
    camera : npr_mi.data.cameras.Camera
        The view.
    depth : (H, W) array
        Distance along each pixel's ray to the visible surface; ``<= 0`` or non-finite on the background.
    offset : float
        Distance of the two samples from the surface point, in voxels of the field (> 0).
    directions : {2, 4}
        Screen directions of the offsets.
    normals : {"auto", "gradient", "cubic", "grid"}
        Normal source.
    along : int
        Normal samples per side, spread along the crease (1–5).

    Returns
    -------
    angle : (H, W) float32
        ``θ = max_k θ_k`` in degrees (0 on the background and where a normal is undefined).
    direction : (H, W) uint8
        Index ``k*`` into the screen directions ``(1,0), (1,1), (0,1), (−1,1)`` (or the first two).
    divergence : (H, W) float32
        ``(n₊ − n₋)·v_k*``: > 0 ridge (convex), < 0 valley (concave).
    """
    if directions not in _DIRS:
        raise ValueError(f"directions: expected 2 or 4, got {directions!r}")
    off = _num("offset", offset)
    if not off > 0:
        raise ValueError(f"offset: must be a finite value > 0 (voxels), got {offset}")
    if not hasattr(camera, "pixel_directions"):
        raise ValueError(f"camera: expected an npr_mi.data.cameras.Camera, got {type(camera).__name__}")
    dep = np.asarray(depth, dtype=np.float32)
    if dep.ndim == 3 and dep.shape[-1] == 1:
        dep = dep[..., 0]
    if dep.shape != (camera.height, camera.width):
        raise ValueError(f"depth: expected a ({camera.height}, {camera.width}) map, got shape {dep.shape}")
    if isinstance(along, bool) or not isinstance(along, (int, np.integer)) or not (1 <= along <= 5):
        raise ValueError(f"along: must be an integer in 1..5, got {along!r}")
    mode = resolve_mode(field, normals)
    dep = np.where(np.isfinite(dep) & (dep > 0), dep, 0.0).astype(np.float32)
    pixels = np.flatnonzero(dep.ravel() > 0)
    angle = np.zeros(dep.size, np.float32)
    direction = np.zeros(dep.size, np.uint8)
    div = np.zeros(dep.size, np.float32)
    a, k, s = _response_at(field, camera, dep, off, mode, directions, along, pixels)
    angle[pixels], direction[pixels], div[pixels] = a, k, s
    return angle.reshape(dep.shape), direction.reshape(dep.shape), div.reshape(dep.shape)


def _response_at(field, camera, dep, offset, mode, directions, along, pixels):
    """:func:`crease_response` (degrees, direction, divergence) at the flat ``pixels`` only (numpy)."""
    if pixels.size == 0:
        return np.zeros(0, np.float32), np.zeros(0, np.uint8), np.zeros(0, np.float32)
    h = float(offset) * float(np.min(field.voxel_size))
    ang, k, s = _response_kernel(field, camera, dep.ravel(), h, mode, _DIRS[directions], int(along), pixels)
    angle = np.degrees(np.asarray(ang.numpy(), np.float64)).astype(np.float32)
    angle = np.where(np.isfinite(angle), angle, 0.0).astype(np.float32)
    return angle, np.asarray(k.numpy(), np.uint8), np.nan_to_num(np.asarray(s.numpy(), np.float32))


# ----------------------------------------------------------------------------- lines ---
def _nms(angle, direction, dirs):
    """Pixels whose angle is a maximum against both neighbours along their own direction."""
    h, w = angle.shape
    pad = np.pad(angle, 1, mode="constant")
    keep = np.zeros(angle.shape, bool)
    for k, (sx, sy) in enumerate(dirs):
        fwd = pad[1 + sy:1 + sy + h, 1 + sx:1 + sx + w]
        bwd = pad[1 - sy:1 - sy + h, 1 - sx:1 - sx + w]
        keep |= (direction == k) & (angle >= fwd) & (angle > bwd)
    return keep


def crease_lines(angle, direction, mask, crease_angle: float = 30.0, low: float = 0.7, directions: int = 4,
                 depth=None, outline_margin: int = 1, min_pixels: int = 4) -> np.ndarray:
    """One-pixel crease lines from a response map (:func:`crease_response`).

    Parameters
    ----------
    angle : (H, W) array
        Response in degrees.
    direction : (H, W) int array
        Direction index of each pixel's response.
    mask : (H, W) bool array
        Object pixels.
    crease_angle : float
        Threshold in degrees (0, 180).
    low : float
        Hysteresis ratio in (0, 1].
    directions : {2, 4}
        The direction set ``direction`` indexes.
    depth : (H, W) array, optional
        The view's depth: pixels near its discontinuities are dropped.
    outline_margin : int
        Margin (pixels) kept free of lines along the outline and depth discontinuities.
    min_pixels : int
        Smallest connected piece kept.

    Returns
    -------
    (H, W) bool
    """
    cfg = CreaseConfig(crease_angle=crease_angle, low=low, directions=directions,
                       outline_margin=outline_margin, min_pixels=min_pixels).validate()
    a = np.nan_to_num(np.asarray(angle, np.float32))
    m = np.asarray(mask, bool)
    if a.shape != m.shape or np.shape(direction) != m.shape:
        raise ValueError(f"angle/direction/mask: shapes differ ({a.shape}, {np.shape(direction)}, {m.shape})")
    if depth is not None and np.shape(depth) != m.shape:
        raise ValueError(f"depth: shape {np.shape(depth)} does not match the mask {m.shape}")
    if not m.any():
        return np.zeros(m.shape, bool)
    # every step is local (within outline_margin + 2 pixels): work on the object's bounding box
    ys, xs = np.nonzero(m)
    pad = cfg.outline_margin + 3
    sl = (slice(max(ys.min() - pad, 0), ys.max() + pad + 1), slice(max(xs.min() - pad, 0), xs.max() + pad + 1))
    out = np.zeros(m.shape, bool)
    out[sl] = _lines_in(a[sl], np.asarray(direction)[sl], m[sl], cfg,
                        None if depth is None else np.asarray(depth)[sl])
    return out


def _lines_in(a, direction, m, cfg, depth):
    """:func:`crease_lines` on a window holding the whole object (and a margin of background)."""
    from scipy import ndimage
    from skimage.morphology import thin

    a = np.where(m, a, 0.0)
    cand = _nms(a, np.asarray(direction), _DIRS[cfg.directions]) & m
    weak = cand & (a > cfg.low * cfg.crease_angle)
    strong = cand & (a > cfg.crease_angle)
    eight = np.ones((3, 3), bool)
    lab, nl = ndimage.label(weak, structure=eight)
    if nl:
        good = np.zeros(nl + 1, bool)
        good[np.unique(lab[strong])] = True
        good[0] = False
        lines = good[lab]
    else:
        lines = weak
    if lines.any():  # thin the bounding box of the lines only (thin's cost grows with the area)
        ys, xs = np.nonzero(lines)
        sl = (slice(max(ys.min() - 1, 0), ys.max() + 2), slice(max(xs.min() - 1, 0), xs.max() + 2))
        lines = lines.copy()
        lines[sl] = thin(lines[sl])
    keep = m
    om = cfg.outline_margin
    if om > 0:
        keep = ndimage.binary_erosion(m, structure=eight, iterations=om, border_value=1)
    if depth is not None:
        from .image import depth_edges

        jumps = depth_edges(depth, m, method="sobel", side="both")
        if om > 0:
            jumps = ndimage.binary_dilation(jumps, structure=eight, iterations=om)
        keep = keep & ~jumps
    lines &= keep
    if cfg.min_pixels > 1 and lines.any():
        lab, nl = ndimage.label(lines, structure=eight)
        sizes = np.bincount(lab.ravel())
        ok = sizes >= cfg.min_pixels
        ok[0] = False
        lines = ok[lab]
    return lines


def field_creases(field, camera, depth, mask=None, config: CreaseConfig | None = None, full_angle: bool = True,
                  **overrides) -> CreaseResult:
    """Crease lines of a field seen from a camera, from the dihedral angle of its normals.

    Parameters
    ----------
    field : npr_mi.field.Field
        The fitted (or voxelised) field.
    camera : npr_mi.data.cameras.Camera
        The view.
    depth : (H, W) array
        Distance along each pixel's ray to the visible surface (the AOV depth, or the scan's
        ``surface_depth``); background ``<= 0`` or non-finite.
    mask : (H, W) bool or float array, optional
        Object coverage (e.g. opacity > 0.5); default ``depth > 0``.
    config : CreaseConfig, optional
        Parameters; keyword ``overrides`` (``crease_angle=...``, ``offset=...``) replace its fields.
    full_angle : bool
        True: ``angle`` is the response everywhere.  False (the same lines, faster): with
        ``normals="both"`` σ's angle is measured only where the grid's exceeds
        ``low · crease_angle`` — elsewhere no line pixel can arise and ``angle`` holds the grid's
        angle, an upper bound of the response below the threshold.

    Returns
    -------
    CreaseResult
        Lines, their depth, ridge/valley labels and the angle map.
    """
    base = CreaseConfig(**(config.to_dict() if config is not None else {}))
    for k, v in overrides.items():
        if not hasattr(base, k):
            raise ValueError(f"{k}: not a crease parameter (choose from {', '.join(asdict(base))})")
        setattr(base, k, v)
    cfg = base.validate()
    dep = np.asarray(depth, dtype=np.float32)
    if dep.ndim == 3 and dep.shape[-1] == 1:
        dep = dep[..., 0]
    valid = np.isfinite(dep) & (dep > 0)
    if mask is None:
        m = valid
    else:
        m = np.asarray(mask)
        if m.shape != dep.shape:
            raise ValueError(f"mask: shape {m.shape} does not match the depth map {dep.shape}")
        m = (m > 0.5 if m.dtype != bool else m) & valid
    dm = np.where(m, dep, 0.0)
    if cfg.normals == "both" and field.has("normal"):
        angle, direction, div = crease_response(field, camera, dm, cfg.offset, cfg.directions, "grid", cfg.along)
        if full_angle:
            a_sig, _, _ = crease_response(field, camera, dm, cfg.offset_sigma, cfg.directions, "cubic", cfg.along)
            angle = np.minimum(angle, a_sig)
        else:  # σ's angle only where the grid's could still make a line pixel
            flat = angle.reshape(-1)
            pix = np.flatnonzero(flat > cfg.low * cfg.crease_angle)
            a_sig, _, _ = _response_at(field, camera, dm.astype(np.float32), cfg.offset_sigma, "cubic",
                                       cfg.directions, cfg.along, pix)
            flat[pix] = np.minimum(flat[pix], a_sig)
    else:
        nm = "cubic" if cfg.normals == "both" else cfg.normals
        angle, direction, div = crease_response(field, camera, dm, cfg.offset, cfg.directions, nm, cfg.along)
    lines = crease_lines(angle, direction, m, cfg.crease_angle, cfg.low, cfg.directions,
                         depth=np.where(m, dep, 0.0), outline_margin=cfg.outline_margin,
                         min_pixels=cfg.min_pixels)
    kind = np.where(lines, np.where(div >= 0, RIDGE, VALLEY), 0).astype(np.int8)
    ldepth = np.where(lines, dep, 0.0).astype(np.float32)
    return CreaseResult(lines=lines, depth=ldepth, kind=kind, angle=np.where(m, angle, 0.0).astype(np.float32),
                        config=cfg.to_dict())
