"""Line-drawing metrics: precision / recall / F against a reference, and cross-view flicker.

Both count line *pixels* matched within a pixel tolerance ``tol``.  The
default ``tol = 1.5`` px accepts a pixel's 8 neighbours (distance 1 or
sqrt(2)) and rejects anything 2 px or farther away: a line drawn one pixel
off is a hit, a line three pixels off is a miss.  (BSDS scales its tolerance
with the image diagonal; line maps here are compared at a fixed resolution,
so the tolerance is absolute.)
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching
from scipy.spatial import cKDTree

__all__ = ["LinePRF", "line_prf", "flicker", "flicker_pairs", "DEFAULT_LINE_TOL"]

#: Default matching tolerance of line metrics, in pixels.
DEFAULT_LINE_TOL = 1.5


class LinePRF(NamedTuple):
    """Precision, recall and F-measure of a line map."""

    precision: float
    recall: float
    f: float


def _line_map(name, x, threshold=0.5):
    a = np.asarray(x)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim != 2:
        raise ValueError(f"{name}: expected an (H, W) line map, got shape {np.shape(x)}")
    if a.dtype == bool:
        return a
    if not np.issubdtype(a.dtype, np.number):
        raise ValueError(f"{name}: expected a bool or numeric array, got dtype {a.dtype}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or inf")
    return a > threshold


def _tol(tol):
    tol = float(tol)
    if not (tol >= 0 and np.isfinite(tol)):
        raise ValueError(f"tol: must be a finite number >= 0 (pixels), got {tol}")
    return tol


def _centres(m):
    ys, xs = np.nonzero(m)
    return np.stack([xs + 0.5, ys + 0.5], axis=-1)


def line_prf(pred, gt, tol: float = DEFAULT_LINE_TOL, threshold: float = 0.5) -> LinePRF:
    """Precision, recall and F of a line map with one-to-one matching (BSDS-style).

    Every predicted line pixel may be matched to at most one reference line
    pixel and vice versa, and only to one within ``tol`` pixels (Euclidean
    distance between pixel centres).  The matching is a maximum-cardinality
    bipartite matching (Hopcroft-Karp) over the candidate pairs found with a
    KD-tree, so a thick prediction cannot claim one reference pixel twice.

    Parameters
    ----------
    pred, gt : (H, W) array_like
        Line maps of the same size: bool, or numeric binarised at ``> threshold``.
    tol : float, optional
        Matching distance in pixels, default 1.5 (8-neighbours match, 2 px
        off does not).
    threshold : float, optional
        Binarisation threshold for numeric maps, default 0.5.

    Returns
    -------
    LinePRF
        ``(precision, recall, f)``: matched / predicted pixels, matched /
        reference pixels and their harmonic mean.  Both maps empty gives
        ``(1, 1, 1)``; exactly one empty gives ``(0, 0, 0)``.

    Examples
    --------
    >>> import numpy as np
    >>> g = np.zeros((8, 8), bool); g[4, 1:7] = True
    >>> line_prf(np.roll(g, 1, axis=0), g).f
    1.0
    """
    p, g = _line_map("pred", pred, threshold), _line_map("gt", gt, threshold)
    if p.shape != g.shape:
        raise ValueError(f"pred: shape {p.shape} does not match gt shape {g.shape}")
    tol = _tol(tol)
    n_p, n_g = int(p.sum()), int(g.sum())
    if n_p == 0 and n_g == 0:
        return LinePRF(1.0, 1.0, 1.0)
    if n_p == 0 or n_g == 0:
        return LinePRF(0.0, 0.0, 0.0)
    cp, cg = _centres(p), _centres(g)
    pairs = cKDTree(cp).sparse_distance_matrix(cKDTree(cg), tol + 1e-9, output_type="ndarray")
    if len(pairs) == 0:
        matched = 0
    else:
        adj = csr_matrix((np.ones(len(pairs), np.int8), (pairs["i"], pairs["j"])), shape=(n_p, n_g))
        matched = int(np.count_nonzero(maximum_bipartite_matching(adj, perm_type="column") >= 0))
    prec, rec = matched / n_p, matched / n_g
    f = 0.0 if matched == 0 else 2.0 * prec * rec / (prec + rec)
    return LinePRF(float(prec), float(rec), float(f))


def _reproject(lines_a, depth_a, cam_a, lines_b, depth_b, cam_b, tol, occlusion_tol):
    """(unstable, checked) counts of a's line pixels reprojected into b."""
    ys, xs = np.nonzero(lines_a)
    d = depth_a[ys, xs]
    ok = np.isfinite(d) & (d > 0)
    ys, xs, d = ys[ok], xs[ok], d[ok]
    if len(d) == 0:
        return 0, 0
    dirs = cam_a.pixel_directions(np.stack([xs + 0.5, ys + 0.5], axis=-1))
    world = cam_a.origin[None, :] + dirs * d[:, None]
    px, dist_b = cam_b.project(world)
    H, W = lines_b.shape
    inside = np.all(np.isfinite(px), axis=1)
    inside &= (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
    px, dist_b = px[inside], dist_b[inside]
    if occlusion_tol is not None and len(px):
        ix = np.clip(np.floor(px).astype(np.int64), 0, [W - 1, H - 1])
        db = depth_b[ix[:, 1], ix[:, 0]]
        hidden = np.isfinite(db) & (db > 0) & (dist_b > db * (1.0 + occlusion_tol))
        px = px[~hidden]
    n = len(px)
    if n == 0:
        return 0, 0
    cb = _centres(lines_b)
    if len(cb) == 0:
        return n, n
    near, _ = cKDTree(cb).query(px, k=1, distance_upper_bound=tol + 1e-9)
    return int(np.count_nonzero(~np.isfinite(near))), n


def flicker_pairs(lines: Sequence, depths: Sequence, cameras: Sequence, tol: float = DEFAULT_LINE_TOL,
                  occlusion_tol: float | None = 0.05, closed: bool = False) -> np.ndarray:
    """Per-pair flicker of a line sequence (see :func:`flicker`).

    Returns
    -------
    (T - 1,) or (T,) ndarray
        For each consecutive pair ``(t, t+1)`` (and ``(T-1, 0)`` when
        ``closed``), the fraction of reprojected line pixels, both ways, that
        land farther than ``tol`` from a line of the other frame.
    """
    from npr_mi.data.cameras import Camera

    lines, depths, cameras = list(lines), list(depths), list(cameras)
    if len(lines) < 2:
        raise ValueError(f"lines: need at least 2 frames, got {len(lines)}")
    if len(depths) != len(lines) or len(cameras) != len(lines):
        raise ValueError(f"depths/cameras: expected {len(lines)} of each (one per frame), "
                         f"got {len(depths)} depths and {len(cameras)} cameras")
    tol = _tol(tol)
    if occlusion_tol is not None:
        occlusion_tol = float(occlusion_tol)
        if not (occlusion_tol >= 0 and np.isfinite(occlusion_tol)):
            raise ValueError(f"occlusion_tol: must be None or a finite number >= 0, got {occlusion_tol}")
    L, D = [], []
    for t, (l, d, c) in enumerate(zip(lines, depths, cameras)):
        if not isinstance(c, Camera):
            raise ValueError(f"cameras[{t}]: expected an npr_mi.data.Camera, got {type(c).__name__}")
        lm = _line_map(f"lines[{t}]", l)
        dm = np.asarray(d, dtype=np.float64)
        if dm.ndim == 3 and dm.shape[2] == 1:
            dm = dm[..., 0]
        if lm.shape != (c.height, c.width) or dm.shape != lm.shape:
            raise ValueError(f"lines[{t}]/depths[{t}]: shapes {lm.shape}/{dm.shape} do not match "
                             f"the camera's {c.height}x{c.width} image")
        L.append(lm)
        D.append(dm)
    T = len(L)
    pairs = [(t, t + 1) for t in range(T - 1)] + ([(T - 1, 0)] if closed else [])
    out = np.zeros(len(pairs))
    for i, (a, b) in enumerate(pairs):                      # frames, not pixels
        bad_f, n_f = _reproject(L[a], D[a], cameras[a], L[b], D[b], cameras[b], tol, occlusion_tol)
        bad_b, n_b = _reproject(L[b], D[b], cameras[b], L[a], D[a], cameras[a], tol, occlusion_tol)
        n = n_f + n_b
        out[i] = (bad_f + bad_b) / n if n else 0.0
    return out


def flicker(lines: Sequence, depths: Sequence, cameras: Sequence, tol: float = DEFAULT_LINE_TOL,
            occlusion_tol: float | None = 0.05, closed: bool = False) -> float:
    """Cross-view flicker of a line sequence along a camera path.

    The line pixels of frame ``t`` are lifted to 3D with their depth
    (distance along the ray through the pixel centre) and camera ``t``,
    projected into camera ``t+1``, and counted as *unstable* when no line
    pixel of frame ``t+1`` lies within ``tol`` pixels.  The same is done from
    ``t+1`` back to ``t``; the pair's flicker is the unstable fraction of both
    directions pooled, and the result is the mean over consecutive pairs.

    Line pixels without a finite positive depth, those that leave the other
    image, and (when ``occlusion_tol`` is set) those landing where the other
    frame's depth map shows a surface more than ``occlusion_tol`` (relative)
    in front of them, cannot be checked and are left out.

    Parameters
    ----------
    lines : sequence of (H, W) array_like
        Line maps, bool or numeric (``> 0.5``), one per frame.
    depths : sequence of (H, W) array_like
        Depth along the ray at (at least) the line pixels; NaN, inf or
        values <= 0 mark it unknown.  Full depth maps also enable the
        occlusion test.
    cameras : sequence of npr_mi.data.Camera
        The cameras of the frames.
    tol : float, optional
        Pixel tolerance, default 1.5.
    occlusion_tol : float or None, optional
        Relative depth margin of the occlusion test (default 0.05); None
        disables it.
    closed : bool, optional
        Also compare the last frame with the first (a closed orbit).

    Returns
    -------
    float
        Flicker in [0, 1]: 0 when every line pixel is found again in the
        neighbouring frames.  Pairs with no checkable line pixel count 0.

    Examples
    --------
    >>> import numpy as np
    >>> from npr_mi.data import Camera, look_at
    >>> cam = Camera(look_at((0, 0, 4.0)), 16, 16, 0.8)
    >>> l = np.zeros((16, 16), bool); l[8, 2:14] = True
    >>> flicker([l, l], [np.full((16, 16), 4.0)] * 2, [cam, cam])
    0.0
    """
    return float(np.mean(flicker_pairs(lines, depths, cameras, tol, occlusion_tol, closed)))
