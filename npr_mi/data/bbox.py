"""The object's box from the data: the visual hull of the masks over all posed views.

A dataset made by npr-mi stores its scene's box in ``meta.json``; a dataset from
elsewhere has only posed images with alpha.  :func:`estimate_bbox` finds the box
of the object from the masks alone, for any scale and offset:

1. a first bound: a cube around the point nearest to every optical axis, as
   large as the farthest camera is from it;
2. a coarse voxel grid in that cube is carved by the masks (:func:`carve_votes`):
   a voxel survives when its projected footprint touches the mask in every view
   that sees it, up to ``tolerance`` views that may disagree (mask noise, a
   sheet seen exactly edge-on); a view whose mask does not touch the image
   border shows the whole object, so it also carves everything outside its
   frustum;
3. the surviving voxels' bounds are refined once with a finer grid inside them,
   then padded by ``margin`` and widened to at least ``min_thickness_voxels``
   voxels of the field grid on every axis (flat objects).

The footprint test is conservative: a voxel that holds any part of the object
is never carved, so thin structures (sheets, rods thinner than a voxel) survive.

:func:`select_bbox` applies the rules of a fit: ``--bbox`` overrides; else
``meta.json``'s box is a hint, used when every mask lies inside its projection and it
is not much larger than the hull box (a warning says why when it is not), else the hull
box; :func:`fit_bbox` makes the field's box of it (a cube, or a box of the object's aspect:
:func:`aspect_box`) and reports it on stderr.
"""
from __future__ import annotations

import numpy as np

#: Default padding of :func:`estimate_bbox` (fraction of the largest extent, each side).
MARGIN = 0.03
#: Default minimum extent of every axis, in voxels of a ``resolution`` grid.
MIN_THICKNESS_VOXELS = 3
#: A hint box is too loose when a face lies beyond the hull box by more than this fraction
#: of the hull's largest extent.
HINT_TOLERANCE = 0.1
#: A hint box crops the object when more than this fraction of a view's mask lies outside
#: its projection.
HINT_CROP = 0.002


def _as_masks(cameras, masks) -> np.ndarray:
    masks = np.asarray(masks)
    if masks.ndim == 4 and masks.shape[-1] in (1, 4):
        masks = masks[..., -1]
    if masks.ndim != 3 or len(masks) != len(cameras) or len(cameras) == 0:
        raise ValueError(f"masks: expected ({len(cameras)}, H, W) alpha masks, got shape {masks.shape}")
    masks = masks.astype(np.float32)
    if not np.all(np.isfinite(masks)):
        raise ValueError("masks: contain NaN or infinite values")
    for i, (c, m) in enumerate(zip(cameras, masks)):
        if m.shape != (c.height, c.width):
            raise ValueError(f"masks: view {i} is {m.shape[1]}x{m.shape[0]}, its camera {c.width}x{c.height}")
    return masks


class _View:
    """One view's binary mask as a summed-area table, and whether it frames the whole object."""

    def __init__(self, cam, mask: np.ndarray, threshold: float):
        b = mask > threshold
        self.cam = cam
        self.h, self.w = b.shape
        self.sat = np.zeros((self.h + 1, self.w + 1), np.int64)
        self.sat[1:, 1:] = b.cumsum(0).cumsum(1)
        border = b[0].any() or b[-1].any() or b[:, 0].any() or b[:, -1].any()
        self.framed = bool(b.any() and not border)
        w2c = np.linalg.inv(cam.c2w)
        self.R, self.t = w2c[:3, :3], w2c[:3, 3]
        self.f = cam.focal

    def votes(self, pts: np.ndarray, rad: float, pixel_margin: float = 1.0, framed_carving: bool = True):
        """``(seen, carved)`` booleans for points ``pts`` (N, 3) with footprints of radius ``rad``;
        ``framed_carving`` False: a framing view does not carve what it does not see."""
        pc = pts @ self.R.T + self.t
        z = -pc[:, 2]
        near = max(rad, 1e-9 * (1.0 + float(np.abs(self.t).max())))
        front = z > 1.5 * near
        zs = np.where(front, z, 1.0)
        xn, yn = pc[:, 0] / zs, pc[:, 1] / zs
        x = self.f * xn + 0.5 * self.w
        y = -self.f * yn + 0.5 * self.h
        # bound of the projected radius of a ball of radius rad (grows off-axis)
        r = self.f * rad / np.maximum(zs - rad, 1e-12) * (1.0 + xn * xn + yn * yn) + pixel_margin
        x0, x1 = np.floor(x - r), np.floor(x + r)
        y0, y1 = np.floor(y - r), np.floor(y + r)
        inside = front & (x1 >= 0) & (x0 <= self.w - 1) & (y1 >= 0) & (y0 <= self.h - 1)
        xa = np.clip(x0, 0, self.w - 1).astype(np.int64)
        xb = np.clip(x1, 0, self.w - 1).astype(np.int64) + 1
        ya = np.clip(y0, 0, self.h - 1).astype(np.int64)
        yb = np.clip(y1, 0, self.h - 1).astype(np.int64) + 1
        s = self.sat
        hit = (s[yb, xb] - s[ya, xb] - s[yb, xa] + s[ya, xa]) > 0
        carved = inside & ~hit
        if self.framed and framed_carving:  # the whole object lies in this view's frustum
            carved |= front & ~inside
            seen = front
        else:
            seen = inside
        return seen, carved


class MaskViews:
    """The masks of posed views prepared once for many :func:`carve_votes` calls.

    Each view's binary mask (alpha above ``threshold``) becomes a summed-area table when this is
    made, not at every call: the box search carves the same views some thirty times, a visual
    hull twice, and a fit's stages carve them again.  Pass it as ``masks`` (with the same
    ``threshold``).  ``memo`` holds results derived from these masks alone, for callers
    that ask for them again (:func:`npr_mi.fit.hull.visual_hull`).

    Parameters
    ----------
    cameras : list of Camera
    masks : (N, H, W) array, or (N, H, W, 4) RGBA images (their alpha is used)
    threshold : float
        Alpha above which a pixel belongs to the mask, in [0, 1).
    """

    def __init__(self, cameras, masks, threshold: float = 0.5):
        if not 0.0 <= threshold < 1.0:
            raise ValueError(f"threshold: must lie in [0, 1), got {threshold}")
        m = _as_masks(cameras, masks)
        self.threshold = float(threshold)
        self.views = [_View(c, a, self.threshold) for c, a in zip(cameras, m)]
        self.memo = {}

    def __len__(self):
        return len(self.views)


def carve_votes(cameras, masks, points, radius: float = 0.0, threshold: float = 0.5,
                tolerance: int = 0, framed_carving: bool = True, pixel_margin: float = 1.0) -> np.ndarray:
    """Which points (balls of radius ``radius``) may belong to the object, by the masks.

    Parameters
    ----------
    cameras : list of Camera
    masks : (N, H, W) array, or MaskViews
        Alpha per view in [0, 1], or the same prepared once (:class:`MaskViews`, made with
        this ``threshold``).
    points : (P, 3) array
        World points (e.g. voxel centres).
    radius : float
        Footprint of each point (world units, >= 0), e.g. half a voxel diagonal: a view
        carves a point only when no mask pixel (alpha > ``threshold``) lies within the
        projection of its ball, so a voxel holding any part of the object is kept.
    threshold : float
        Alpha above which a pixel belongs to the mask, in [0, 1).
    tolerance : int
        Views that may carve a point that is still kept (>= 0).  A view with an empty
        mask (nothing above ``threshold``) never carves: it is a sheet seen edge-on or a
        view of nothing, and would carve everything.
    framed_carving : bool
        A view whose mask does not touch the image border also carves the points it
        does not see (outside its frustum); otherwise such points are left alone.
    pixel_margin : float
        Pixels added to every projected footprint (>= 0): 1 keeps a point of the object
        whose own pixel fell below ``threshold`` (partial coverage at an edge, a line
        thinner than a pixel) as long as a neighbouring pixel is in the mask.

    Returns
    -------
    (P,) bool
        Kept: seen by at least one view and carved by at most ``tolerance`` views.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(pts)):
        raise ValueError("points: contain NaN or infinite values")
    if not (radius >= 0 and np.isfinite(radius)):
        raise ValueError(f"radius: must be finite and >= 0, got {radius}")
    if not 0.0 <= threshold < 1.0:
        raise ValueError(f"threshold: must lie in [0, 1), got {threshold}")
    if int(tolerance) != tolerance or tolerance < 0:
        raise ValueError(f"tolerance: expected an integer >= 0, got {tolerance}")
    if not (pixel_margin >= 0 and np.isfinite(pixel_margin)):
        raise ValueError(f"pixel_margin: must be finite and >= 0, got {pixel_margin}")
    if isinstance(masks, MaskViews):
        if len(masks) != len(cameras):
            raise ValueError(f"masks: prepared for {len(masks)} views, got {len(cameras)} cameras")
        if masks.threshold != float(threshold):
            raise ValueError(f"masks: prepared with threshold {masks.threshold}, got {threshold}")
        views = masks.views
    else:
        views = MaskViews(cameras, masks, threshold).views
    alive = np.arange(len(pts))
    n_carved = np.zeros(len(pts), np.int32)
    n_seen = np.zeros(len(pts), np.int32)
    for v in views:
        if len(alive) == 0:
            break
        if not v.sat[-1, -1]:  # an empty mask (e.g. a sheet seen exactly edge-on) has no say
            continue
        seen, carved = v.votes(pts[alive], float(radius), float(pixel_margin), bool(framed_carving))
        n_seen[alive] += seen
        n_carved[alive] += carved
        alive = alive[n_carved[alive] <= tolerance]
    keep = np.zeros(len(pts), bool)
    keep[alive] = n_seen[alive] > 0
    return keep


def _grid(lo, hi, res):
    """Voxel centres (res³, 3) of the box, indexed [z, y, x], and the voxel size (3,)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    vs = (hi - lo) / res
    ax = [lo[a] + (np.arange(res) + 0.5) * vs[a] for a in range(3)]
    zz, yy, xx = np.meshgrid(ax[2], ax[1], ax[0], indexing="ij")
    return np.stack([xx, yy, zz], -1).reshape(-1, 3), vs


def camera_bound(cameras) -> tuple[np.ndarray, np.ndarray]:
    """A cube that holds the object: centred on the point nearest to every optical axis
    (least squares), with the distance of the farthest camera as half-size."""
    o = np.array([c.origin for c in cameras])
    d = np.array([c.forward for c in cameras])
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for oi, di in zip(o, d):
        P = np.eye(3) - np.outer(di, di)
        A += P
        b += P @ oi
    if np.linalg.cond(A) < 1e6:
        c = np.linalg.solve(A, b)
    else:  # parallel axes (one view, or a forward-facing rig): in front of the cameras, as far
        # as the rig is wide (a single camera gives no scale at all: one world unit)
        dist = float(np.linalg.norm(o.max(0) - o.min(0))) or 1.0
        c = o.mean(0) + d.mean(0) * dist
    h = float(np.max(np.linalg.norm(o - c, axis=1)))
    if not h > 0:
        h = 1.0
    return c - h, c + h


def _kept_bounds(cameras, masks, lo, hi, res, threshold, tolerance):
    pts, vs = _grid(lo, hi, res)
    keep = carve_votes(cameras, masks, pts, radius=0.5 * float(np.linalg.norm(vs)),
                       threshold=threshold, tolerance=tolerance, pixel_margin=0.0)
    if not keep.any():
        return None
    k = pts[keep]
    return k.min(0) - 0.5 * vs, k.max(0) + 0.5 * vs, vs


def _scan_bounds(cameras, masks, lo, hi, res, threshold, tolerance, batch: int = 3):
    """Bounds of the kept voxels of a ``res`` grid in the box, found by carving slabs inwards
    from each of the six faces until one holds a kept voxel (the interior is never carved)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    vs = (hi - lo) / res
    rad = 0.5 * float(np.linalg.norm(vs))
    ax = [lo[a] + (np.arange(res) + 0.5) * vs[a] for a in range(3)]
    out_lo, out_hi = lo.copy(), hi.copy()
    for a in range(3):
        b, c = [x for x in range(3) if x != a]
        ub, uc = np.meshgrid(ax[b], ax[c], indexing="ij")
        for side in (0, 1):
            order = np.arange(res) if side == 0 else np.arange(res)[::-1]
            found = None
            for s in range(0, res, batch):
                idx = order[s:s + batch]
                pts = np.empty((len(idx), ub.size, 3))
                pts[..., a] = ax[a][idx][:, None]
                pts[..., b] = ub.ravel()[None]
                pts[..., c] = uc.ravel()[None]
                keep = carve_votes(cameras, masks, pts.reshape(-1, 3), radius=rad, threshold=threshold,
                                   tolerance=tolerance, pixel_margin=0.0).reshape(len(idx), -1).any(1)
                if keep.any():
                    found = idx[int(np.argmax(keep))]
                    break
            if found is None:
                return None
            if side == 0:
                out_lo[a] = ax[a][found] - 0.5 * vs[a]
            else:
                out_hi[a] = ax[a][found] + 0.5 * vs[a]
    return out_lo, out_hi, vs


def estimate_bbox(cameras, masks, margin: float = MARGIN, min_thickness_voxels: float = MIN_THICKNESS_VOXELS,
                  resolution: int = 128, threshold: float = 0.5, tolerance: int | None = None,
                  coarse_resolution: int = 48, fine_resolution: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """The object's box from the visual hull of the masks of all views.

    Parameters
    ----------
    cameras : list of Camera
    masks : (N, H, W) array, or (N, H, W, 4) RGBA images (their alpha is used)
    margin : float
        Padding on each side, as a fraction of the largest extent (>= 0).
    min_thickness_voxels : float
        Every axis spans at least this many voxels of a cubic ``resolution`` grid
        over the largest extent (flat objects), >= 0.
    resolution : int
        The voxels per axis of the field that will fill the box (sets the minimum thickness).
    threshold : float
        Alpha above which a pixel belongs to the mask.
    tolerance : int, optional
        Views that may disagree with the hull (default: one in twenty views, at least one
        from 4 views on).
    coarse_resolution, fine_resolution : int
        Voxels per axis of the first carving (in :func:`camera_bound`'s cube) and of the refinement.

    Returns
    -------
    bbox_min, bbox_max : (3,) float64 arrays

    Raises
    ------
    ValueError
        Invalid arguments, or masks whose visual hull is empty (no mask, or poses that
        do not agree with the masks).
    """
    masks = _as_masks(cameras, masks)
    if not (margin >= 0 and np.isfinite(margin)):
        raise ValueError(f"margin: must be finite and >= 0, got {margin}")
    if not (min_thickness_voxels >= 0 and np.isfinite(min_thickness_voxels)):
        raise ValueError(f"min_thickness_voxels: must be finite and >= 0, got {min_thickness_voxels}")
    for name, v in (("resolution", resolution), ("coarse_resolution", coarse_resolution),
                    ("fine_resolution", fine_resolution)):
        if int(v) != v or v < 2:
            raise ValueError(f"{name}: expected an integer >= 2, got {v}")
    if tolerance is None:
        tolerance = max(len(cameras) // 20, 1 if len(cameras) >= 4 else 0)
    if not np.any(masks > threshold):
        raise ValueError("masks: every mask is empty (no alpha above "
                         f"{threshold}), the object's box cannot be found")
    lo, hi = camera_bound(cameras)
    masks = MaskViews(cameras, masks, threshold)  # some thirty carvings of the same views
    found = None
    for _ in range(3):  # grow the first bound while the hull touches it
        found = _kept_bounds(cameras, masks, lo, hi, coarse_resolution, threshold, tolerance)
        if found is None:
            break
        klo, khi, vs = found
        touch = np.any(klo <= lo + 0.5 * vs) or np.any(khi >= hi - 0.5 * vs)
        if not touch:
            break
        c, h = 0.5 * (lo + hi), hi - lo
        lo, hi = c - h, c + h
    if found is None:
        raise ValueError("masks: the visual hull of the masks is empty (do the camera poses "
                         "agree with the masks?)")
    klo, khi, vs = found
    flo, fhi = klo - vs, khi + vs
    fine = _scan_bounds(cameras, masks, flo, fhi, fine_resolution, threshold, tolerance)
    if fine is not None:
        klo, khi, _ = fine
    return pad_bbox(klo, khi, margin, min_thickness_voxels, resolution)


def pad_bbox(bbox_min, bbox_max, margin: float = MARGIN, min_thickness_voxels: float = MIN_THICKNESS_VOXELS,
             resolution: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """Pad a box by ``margin`` × its largest extent on each side, and widen every axis
    to at least ``min_thickness_voxels`` voxels of a ``resolution`` grid over the largest
    extent (a flat box gets a thickness).  The largest extent must be > 0."""
    lo = np.asarray(bbox_min, np.float64).reshape(3)
    hi = np.asarray(bbox_max, np.float64).reshape(3)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
        raise ValueError(f"bbox: expected finite [min xyz], [max xyz] with max >= min, "
                         f"got {lo.tolist()}, {hi.tolist()}")
    ext = float(np.max(hi - lo))
    if not ext > 0:
        raise ValueError(f"bbox: the box {lo.tolist()}, {hi.tolist()} is a point")
    lo, hi = lo - margin * ext, hi + margin * ext
    L = float(np.max(hi - lo))
    t = min_thickness_voxels * L / resolution
    c = 0.5 * (lo + hi)
    half = np.maximum(0.5 * (hi - lo), 0.5 * t)
    return c - half, c + half


def parse_bbox(text: str) -> tuple[np.ndarray, np.ndarray]:
    """``"xmin,ymin,zmin,xmax,ymax,zmax"`` -> ``(bbox_min, bbox_max)``; ValueError naming the problem."""
    try:
        v = [float(x) for x in str(text).split(",")]
    except ValueError:
        raise ValueError(f"expected xmin,ymin,zmin,xmax,ymax,zmax, got {text!r}") from None
    if len(v) != 6 or not all(np.isfinite(v)):
        raise ValueError(f"expected 6 finite numbers xmin,ymin,zmin,xmax,ymax,zmax, got {text!r}")
    lo, hi = np.array(v[:3]), np.array(v[3:])
    if not np.all(hi > lo):
        raise ValueError(f"expected max > min on every axis, got {text!r}")
    return lo, hi


def boxes_agree(a, b, tol: float = HINT_TOLERANCE) -> bool:
    """True when every face of box ``a`` lies within ``tol`` × the largest extent of box ``b``."""
    a = np.asarray(a, np.float64).reshape(2, 3)
    b = np.asarray(b, np.float64).reshape(2, 3)
    ext = float(np.max(np.maximum(a[1] - a[0], b[1] - b[0])))
    return bool(np.all(np.abs(a - b) <= tol * ext))


def mask_outside_box(cameras, masks, bbox_min, bbox_max, threshold: float = 0.5,
                     slack_px: float = 1.5) -> float:
    """Largest fraction, over the views, of mask pixels (alpha > ``threshold``) whose centres
    lie more than ``slack_px`` pixels outside the projection of the box: above 0 the box
    crops the object.  Views that see a box corner behind the camera are skipped."""
    from scipy.spatial import ConvexHull, QhullError

    masks = _as_masks(cameras, masks)
    lo, hi = np.asarray(bbox_min, np.float64), np.asarray(bbox_max, np.float64)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    worst = 0.0
    for cam, m in zip(cameras, masks):
        ys, xs = np.nonzero(m > threshold)
        if len(xs) == 0:
            continue
        px, _ = cam.project(corners)
        if not np.all(np.isfinite(px)):
            continue
        try:
            eq = ConvexHull(px).equations  # unit normals: signed distance in pixels
        except QhullError:  # the box projects to a segment (seen edge-on)
            continue
        q = np.stack([xs + 0.5, ys + 0.5], -1)
        d = (q @ eq[:, :2].T + eq[:, 2]).max(1)
        worst = max(worst, float(np.mean(d > slack_px)))
    return worst


def select_bbox(cameras, masks, override=None, hint=None, resolution: int = 128,
                margin: float = MARGIN, min_thickness_voxels: float = MIN_THICKNESS_VOXELS):
    """The object box of a fit and where it comes from.

    Parameters
    ----------
    cameras, masks
        As :func:`estimate_bbox`.
    override : ([3], [3]) or None
        A box given by the user (``--bbox``): used as it is.
    hint : [[min xyz], [max xyz]] or None
        A box stored with the dataset (``meta.json``): used when it holds every mask
        (:func:`mask_outside_box`) and is not much larger than the hull of the masks,
        else the hull box is used and a warning says so.  A hint is also the fallback when the masks carve nothing.
        It gets no margin (it is exact), only the minimum thickness.

    Returns
    -------
    bbox_min, bbox_max : (3,) arrays
    source : str
        ``"--bbox"``, ``"meta.json"`` (agreeing with the masks), ``"masks"``, or
        ``"meta.json (masks empty)"``.
    warning : str or None
        Why the hint was not used, or why the masks were not.
    """
    if override is not None:
        lo, hi = box_arrays(*override, what="--bbox")
        return lo, hi, "--bbox", None
    hint_box = None
    if hint is not None:
        try:
            h = np.asarray(hint, np.float64).reshape(2, 3)
            hint_box = pad_bbox(h[0], h[1], 0.0, min_thickness_voxels, resolution)
        except (ValueError, TypeError):
            hint_box = None
    try:
        lo, hi = estimate_bbox(cameras, masks, margin=margin, min_thickness_voxels=min_thickness_voxels,
                               resolution=resolution)
    except ValueError as e:
        if hint_box is None:
            raise
        return hint_box[0], hint_box[1], "meta.json (masks empty)", f"{e}; using meta.json's bbox"
    if hint_box is None:
        warn = None if hint is None else "meta.json: bbox is not a valid box; using the masks' visual hull"
        return lo, hi, "masks", warn
    crop = mask_outside_box(cameras, masks, hint_box[0], hint_box[1])
    ext = float(np.max(hi - lo))
    loose = np.any(hint_box[0] < lo - HINT_TOLERANCE * ext) or np.any(hint_box[1] > hi + HINT_TOLERANCE * ext)
    if crop <= HINT_CROP and not loose:
        return hint_box[0], hint_box[1], "meta.json", None
    why = (f"crops the object ({100 * crop:.1f} % of a mask outside it)" if crop > HINT_CROP
           else "is much larger than the object")
    return lo, hi, "masks", (f"meta.json: bbox {fmt_box(*hint_box)} {why}; using the masks' visual hull "
                             f"{fmt_box(lo, hi)}")


def fmt_box(lo, hi) -> str:
    """``[x, y, z] .. [x, y, z]`` with 4 significant digits."""
    f = lambda v: "[" + ", ".join(f"{x:.4g}" for x in np.asarray(v, np.float64)) + "]"  # noqa: E731
    return f"{f(lo)} .. {f(hi)}"


def box_arrays(bbox_min, bbox_max, what: str = "bbox") -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` as (3,) float64 arrays, finite with ``hi > lo`` on every axis (else a
    ``ValueError`` naming ``what``)."""
    lo, hi = (np.asarray(x, np.float64).reshape(3) for x in (bbox_min, bbox_max))
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise ValueError(f"{what}: expected max > min on every axis, got {lo.tolist()}, {hi.tolist()}")
    return lo, hi


def cube_box(bbox_min, bbox_max, margin: float = 0.06) -> tuple[np.ndarray, np.ndarray]:
    """The cube around ``bbox`` with the centre of ``bbox``: its side is the largest side × (1 + ``margin``)."""
    lo, hi = box_arrays(bbox_min, bbox_max)
    c = 0.5 * (lo + hi)
    h = 0.5 * float(np.max(hi - lo)) * (1.0 + margin)
    return c - h, c + h


def aspect_box(bbox_min, bbox_max, margin: float = 0.06, cells: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """A box around ``bbox`` that follows its aspect, for grids of cubic voxels.

    Every side is padded by ``margin`` × the largest side in all (half on each end), then
    rounded up to a whole number of cells of ``side / cells``, where ``side`` is the padded
    largest side: a grid of ``k · cells`` voxels along the largest side
    (:func:`npr_mi.field.grid.grid_shape`) then has exactly cubic voxels on every axis.
    The centre stays where it was.
    """
    lo, hi = box_arrays(bbox_min, bbox_max)
    if margin < 0 or int(cells) < 1:
        raise ValueError(f"margin/cells: expected >= 0 / >= 1, got {margin}/{cells}")
    side = float(np.max(hi - lo)) * (1.0 + margin)
    cell = side / int(cells)
    n = np.maximum(1, np.ceil(((hi - lo) + margin * float(np.max(hi - lo))) / cell - 1e-9))
    c = 0.5 * (lo + hi)
    return c - 0.5 * n * cell, c + 0.5 * n * cell


def fit_bbox(cameras, masks, hint=None, override=None, resolution: int = 128,
             margin: float = 0.06, report: bool = True, aspect: bool = False,
             cells: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """The box of a fitted field: ``override`` (``--bbox``) as it is; else a box around
    :func:`select_bbox`'s object box, padded by ``margin`` × its largest extent: a cube,
    or with ``aspect`` a box of the object's aspect in whole cells of ``side / cells``
    (:func:`aspect_box`), whose grids then spend no voxels on empty axes.

    With ``report`` (and not ``--quiet``) one line on stderr gives the box and where it
    comes from, and one more any warning of :func:`select_bbox`.

    Returns
    -------
    bbox_min, bbox_max : (3,) float64 arrays
    """
    import sys

    from npr_mi.utils import quiet

    masks = _as_masks(cameras, masks)
    lo, hi, source, warning = select_bbox(cameras, masks, override=override, hint=hint,
                                          resolution=resolution)
    if source != "--bbox":
        lo, hi = aspect_box(lo, hi, margin, cells) if aspect else cube_box(lo, hi, margin)
    if report and not quiet():
        if warning:
            print(f"npr-mi: warning: {warning}", file=sys.stderr)
        print(f"fit: box {fmt_box(lo, hi)} (from {source})", file=sys.stderr)
    return lo, hi
