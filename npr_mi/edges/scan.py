"""The volumetric silhouette scan: silhouettes of a density field found slice by slice in depth.

(Above 400 lines on purpose: the method, its units and the two kernels that implement it, with
the work they skip, are read together.)

The field is cut into **camera-centred spherical shells** ``t_i = t_0 + (i + ½)·step`` (``t`` is
the distance along each pixel's ray, the depth convention of npr-mi; ``t_0`` is a multiple of
the step, so the shells sit on a lattice fixed by the camera whatever depth range is skipped).
Shells rather than planes because (a) every ray then advances by the same length ``δ = step``
per slice, so a per-slice opacity means the same thing in the centre and at the border of the
image, and (b) the stored depth of a silhouette point is directly the depth of our depth maps.

Occupancy of pixel ``p`` on slice ``i`` (σ_i is the density at ``o + t_i·d_p``):

* ``mode="sigma"`` (Eq. 6): ``S_i = σ_i ≥ σ_min``.
* ``mode="opacity"`` (Eq. 7–10): ``α_i = 1 − exp(−σ_i δ)``, ``A_i = A_{i−1} + α_i (1 − A_{i−1})``,
  ``A_0 = 0``; ``S_i = A_i > A_min`` while no earlier slice was occupied, ``S_i = α_i > α_min·A_i``
  if ``S_{i−1}``, false otherwise (one occupied run per ray).

Per slice, *boundary* pixels are those that are not occupied, not covered by an earlier slice
(occlusion) and have an occupied 4-neighbour; they become *candidates* and remember the depth
``t_i`` at which they were first met.  A candidate that no longer touches the occupied slice is
finalised as a silhouette point; a candidate whose own ray becomes occupied while it still
touches the slice lies on the continuing surface and is dropped, unless it is met far in front
of its own surface (a *depth jump*, below); candidates still open after the last slice are
finalised.

Depth jumps: where a part occludes a surface it touches or stands on (a post on a plate, a rib
of a bar over the bar), the occluder's occupied run still covers the neighbours at the depth of
the occluded surface, so the rule above would drop the whole contour.  A candidate ``p`` first
met on slice ``i_b`` whose own ray becomes occupied on slice ``f_p`` while still touching is
kept when the jump ``(f_p − i_b)·step`` exceeds

* ``jump`` pixel footprints at its surface (``t · |d_p − d_q|``, the width of a pixel at depth
  ``t``): one smooth surface seen at angle θ from its normal steps by ``footprint · tan θ``
  between neighbouring rays, so 3 keeps surfaces up to about 72° continuing;
* ``jump_voxels`` voxels (the stair steps of a voxelised surface seen obliquely);
* ``jump_ratio`` times p's own depth slope, the step from ``p`` to the neighbour opposite its
  nearest one (a steep but smooth surface steps alike on both sides of ``p``; an occluded one
  continues flat).  With that neighbour empty, ``p`` is on the rim of the outline, whose line
  the pixel outside holds, and is dropped.

Defaults from the contour benchmark (``benchmarks/contours.py``) and the mesh-field silhouette
F of ``benchmarks/edges_time_vs_error.py``; ``jump=None`` gives the plain rule.

Units
-----
``σ_min`` is a density (per world unit of length, like ``Field.sigma``); left at its default it
is :data:`SIGMA_MIN_REF` in the reference units of :mod:`npr_mi.field.units` (per unit length of
the field's box rescaled to a largest side of 2.12), i.e. ``SIGMA_MIN_REF · 2.12 / side`` in world
units, so the σ scan of a scene scaled by ``s`` finds the same silhouettes (``sigma_eps``
likewise).  ``A_min`` is an
accumulated opacity, dimensionless and independent of the step.  ``α_min`` compares a slice
opacity with ``A``: to keep its meaning when ``step`` changes, ``α`` in the continuation test
is the opacity of a slab of thickness ``alpha_length`` (world units) at the local density,
``α^ℓ_i = 1 − exp(−σ_i ℓ)`` — by default one voxel of the field.  ``alpha_length="step"`` gives the
literal per-slice form ``α_i`` of the method (whose meaning then follows the step).
The accumulation of ``A`` always uses the true slice thickness ``δ = step``.

Implementation
--------------
``S_i(p)`` depends on ``p``'s own ray only, so the scan runs as two symbolic Dr.Jit loops over
the slices (one kernel each, no per-slice recompilation): the first marches every ray and
records its occupancy bits (32 slices per word); the second applies the boundary / candidate /
finalise rules per pixel, reading the 4 neighbours' bits of the same slice.  This gives exactly
the result of a slice-synchronous sweep.  Work is skipped where nothing can change:

* each ray is marched only through the box of voxels that can be occupied (σ ≥ σ_min for the
  σ scan, σ > ``sigma_eps`` for the opacity scan), so the slices span just the depth interval
  where the field is occupied in this view;
* inside it, a ray jumps over blocks of :data:`BLOCK_VOXELS`³ voxels where σ cannot reach that
  level (:func:`occupied_blocks`; no slice there can be occupied, and in the opacity scan an
  occupied run ends in one), landing on the first slice of the lattice past the block;
* in the opacity scan a ray stops after its occupied run ends (Eq. 10 allows no second run);
* the second loop of a pixel runs only from its neighbours' first occupied slice until the
  pixel is finalised or covered.

Rays, their box intervals and the depth extent of the view are computed on the device
(:func:`npr_mi.field.march.camera_rays`, opaque camera parameters); the occupied box and blocks
of a field are computed once and kept with it (dropped by ``Field.invalidate``).  Only the
results come back to the host.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field as dc_field

import drjit as dr
import mitsuba as mi
import numpy as np

from npr_mi.field.grid import ray_box, ray_box_np
from npr_mi.jit import safe_normalize, upload

_NONE = 0xFFFFFFFF


@dataclass
class ScanConfig:
    """Parameters of :func:`scan` (serialisable with :meth:`to_dict`).

    Attributes
    ----------
    mode : {"opacity", "sigma"}
        Occupancy test: accumulated opacity (Eq. 7–10) or density threshold (Eq. 6).
    sigma_min : float or None
        Density threshold of the σ scan (per world unit).  None (default):
        :data:`SIGMA_MIN_REF` (10, the best of {2, 4, 6, 8, 10} on mesh-voxelised fields of
        [-1, 1]³ objects, σ = 50 inside) in reference units, i.e. ``10 · k`` with
        ``k = density_scale(field box)`` (:func:`resolve_config`).
    A_min : float
        Accumulated-opacity threshold of the first occupied slice, in [0, 1].
    alpha_min : float
        Continuation threshold relative to ``A``, >= 0.
    step : float or None
        Slice spacing along the rays (world units); default half the smallest voxel size.
    n_slices : int or None
        Instead of ``step``: this many slices across the view's occupied depth interval.
    alpha_length : float, "step" or None
        Slab thickness of ``α`` in the continuation test (world units); None: one voxel;
        "step": the slice spacing (the literal per-slice form).
    sigma_eps : float or None
        Densities (per world unit) at or below this are treated as empty when bounding the
        march of the opacity scan.  None (default): :data:`SIGMA_EPS_REF` (1e-4) in reference
        units, ``1e-4 · k``.
    skip_empty : bool
        Skip work (see the module notes).  False marches every ray across the whole field box
        at the fixed step, to the end (the baseline of the benchmarks; same silhouettes).
    jump : float or None
        Depth jump, in pixel footprints at the candidate's own surface, above which a candidate
        whose own ray becomes occupied while it still touches the slice is kept as an occluding
        contour (see the module notes).  None: never (the candidate is always dropped).
    jump_ratio : float or None
        The jump must also exceed this many times the candidate's own depth slope (module
        notes); None: no slope test (the rim of the outline is still excluded).
    jump_voxels : float
        The jump must also exceed this many voxels of the field, >= 0.
    """

    mode: str = "opacity"
    sigma_min: float | None = None
    A_min: float = 0.6
    alpha_min: float = 0.1
    step: float | None = None
    n_slices: int | None = None
    alpha_length: float | str | None = None
    sigma_eps: float | None = None
    skip_empty: bool = True
    jump: float | None = 3.0
    jump_ratio: float | None = 3.0
    jump_voxels: float = 5.0

    def validate(self) -> "ScanConfig":
        if self.mode not in ("opacity", "sigma"):
            raise ValueError(f"mode: expected 'opacity' or 'sigma', got {self.mode!r}")
        if self.sigma_min is not None and not (np.isfinite(self.sigma_min) and self.sigma_min >= 0):
            raise ValueError(f"sigma_min: must be a finite value >= 0, got {self.sigma_min}")
        if not (0.0 <= self.A_min <= 1.0):
            raise ValueError(f"A_min: must lie in [0, 1], got {self.A_min}")
        if not np.isfinite(self.alpha_min) or self.alpha_min < 0:
            raise ValueError(f"alpha_min: must be a finite value >= 0, got {self.alpha_min}")
        if self.step is not None and self.n_slices is not None:
            raise ValueError("step, n_slices: give at most one of them")
        if self.step is not None and not (np.isfinite(self.step) and self.step > 0):
            raise ValueError(f"step: must be a finite value > 0, got {self.step}")
        if self.n_slices is not None and int(self.n_slices) < 1:
            raise ValueError(f"n_slices: must be >= 1, got {self.n_slices}")
        al = self.alpha_length
        if al is not None and al != "step" and not (isinstance(al, (int, float)) and np.isfinite(al) and al > 0):
            raise ValueError(f"alpha_length: must be > 0, 'step' or None, got {al!r}")
        if self.sigma_eps is not None and not (np.isfinite(self.sigma_eps) and self.sigma_eps >= 0):
            raise ValueError(f"sigma_eps: must be >= 0, got {self.sigma_eps}")
        if self.jump is not None and not (isinstance(self.jump, (int, float)) and np.isfinite(self.jump)
                                          and self.jump > 0):
            raise ValueError(f"jump: must be a finite value > 0 or None, got {self.jump!r}")
        jr = self.jump_ratio
        if jr is not None and not (isinstance(jr, (int, float)) and np.isfinite(jr) and jr >= 0):
            raise ValueError(f"jump_ratio: must be a finite value >= 0 or None, got {jr!r}")
        if not (isinstance(self.jump_voxels, (int, float)) and np.isfinite(self.jump_voxels)
                and self.jump_voxels >= 0):
            raise ValueError(f"jump_voxels: must be a finite value >= 0, got {self.jump_voxels!r}")
        return self

    def to_dict(self) -> dict:
        return asdict(self)


#: Default σ-scan threshold, in reference units (:mod:`npr_mi.field.units`).
SIGMA_MIN_REF = 10.0
#: Default emptiness level of the opacity scan's bounds, in reference units.
SIGMA_EPS_REF = 1e-4


def resolve_config(cfg: ScanConfig, field) -> ScanConfig:
    """``cfg`` with its density defaults (None) turned into world densities of ``field``'s box.

    ``sigma_min`` → ``SIGMA_MIN_REF · k`` and ``sigma_eps`` → ``SIGMA_EPS_REF · k`` with
    ``k = density_scale(field.bbox_min, field.bbox_max)``; values given explicitly are kept
    (they are world densities).
    """
    from dataclasses import replace

    from npr_mi.field.units import density_scale

    k = density_scale(field.bbox_min, field.bbox_max)
    return replace(cfg, sigma_min=SIGMA_MIN_REF * k if cfg.sigma_min is None else float(cfg.sigma_min),
                   sigma_eps=SIGMA_EPS_REF * k if cfg.sigma_eps is None else float(cfg.sigma_eps))


@dataclass
class ScanResult:
    """Output of :func:`scan`.  Unpacks as ``silhouette, depth = scan(...)``.

    Attributes
    ----------
    silhouette : (H, W) bool
        Silhouette points.
    depth : (H, W) float32
        Depth (distance along the ray) at which each silhouette point was first met; 0 elsewhere.
    surface_depth : (H, W) float32
        Depth of each pixel's first occupied slice; 0 where the ray is never occupied.
    occupied : (H, W) bool
        Pixels whose ray is occupied on some slice (the object's coverage).
    step : float
        Slice spacing used (world units).
    n_slices : int
        Slices across the view's occupied depth interval.
    t_range : (float, float)
        Depth interval covered by the slices.
    lookups : int
        Field lookups made (σ evaluations).
    lookups_full_box : int
        Lookups a fixed sweep of every pixel across the whole field box would make at this step.
    config : dict
        The :class:`ScanConfig` used, as a dict.
    """

    silhouette: np.ndarray
    depth: np.ndarray
    surface_depth: np.ndarray
    occupied: np.ndarray
    step: float
    n_slices: int
    t_range: tuple
    lookups: int
    lookups_full_box: int
    config: dict = dc_field(default_factory=dict)

    def __iter__(self):
        return iter((self.silhouette, self.depth))


# ----------------------------------------------------------------------------- rays ---
def _view_rays(camera_or_sensor):
    """Dr.Jit ray origins/directions (unit) through the pixel centres, row-major, and (H, W)."""
    from ..data.cameras import Camera
    from ..field.march import camera_rays

    if isinstance(camera_or_sensor, Camera):
        o, d, _ = camera_rays(camera_or_sensor)
        return o, d, camera_or_sensor.height, camera_or_sensor.width
    if isinstance(camera_or_sensor, mi.Sensor):
        sensor = camera_or_sensor
        w, h = (int(v) for v in sensor.film().crop_size())
        idx = dr.arange(mi.UInt32, w * h)
        W = dr.opaque(mi.UInt32, w)
        pos = mi.Point2f(mi.Float(idx % W) + 0.5, mi.Float(idx // W) + 0.5)
        uv = pos / mi.Vector2f(dr.opaque(mi.Float, w), dr.opaque(mi.Float, h))
        ray, _ = sensor.sample_ray(0.0, 0.5, uv, mi.Point2f(0.5))
        d, _ = safe_normalize(mi.Vector3f(ray.d), mi.Vector3f(0.0, 0.0, -1.0))
        return mi.Point3f(ray.o), d, h, w
    raise ValueError(f"camera_or_sensor: expected an npr_mi Camera or a mi.Sensor, "
                     f"got {type(camera_or_sensor).__name__}")


def _slab(o, d, lo, hi):
    """Ray/box entry and exit distances (numpy, vectorised); exit < entry where missed."""
    tn, tf, _ = ray_box_np(lo, hi, o, d)
    return tn, tf


def occupied_box(field, threshold: float, strict: bool = False):
    """World box that contains every point where the trilinear σ can reach ``threshold``.

    Voxel centres with σ >= threshold (``>`` if ``strict``), padded by one voxel (a trilinear value is
    a convex combination of the 8 surrounding centres).  Returns ``None`` when no voxel qualifies.
    """
    s = field.lattice_sigma()  # the band's lattice where the field has one
    m = (s > threshold) if strict else (s >= threshold)
    m &= np.isfinite(s)
    if not m.any():
        return None
    vs = field.lattice_voxel_size
    idx = []
    for ax in (2, 1, 0):  # storage axes of world x, y, z
        other = tuple(a for a in range(3) if a != ax)
        nz = np.flatnonzero(m.any(axis=other))
        idx.append((nz[0], nz[-1]))
    lo = np.array([field.bbox_min[a] + (idx[a][0] + 0.5 - 1.0) * vs[a] for a in range(3)])
    hi = np.array([field.bbox_min[a] + (idx[a][1] + 0.5 + 1.0) * vs[a] for a in range(3)])
    return np.maximum(lo, field.bbox_min), np.minimum(hi, field.bbox_max)


def _cached_box(field, threshold: float, strict: bool):
    """:func:`occupied_box` kept with the field's other derived data (dropped by ``Field.invalidate``)."""
    key = ("scan.occupied_box", float(threshold), bool(strict))
    hit = field._occ.get(key)
    if hit is None or hit[0] is not field.sigma:
        hit = (field.sigma, occupied_box(field, threshold, strict))
        field._occ[key] = hit
    return hit[1]


#: Side of the empty-space blocks of the march, in voxels.
BLOCK_VOXELS = 4


def occupied_blocks(field, threshold: float, strict: bool = False, block: int | None = None) -> np.ndarray:
    """(Z, Y, X) bool grid of ``block``³-voxel blocks where the trilinear σ can reach ``threshold``.

    A block is empty when no voxel centre within one voxel of it has σ >= threshold (``>`` if
    ``strict``): the trilinear σ of every point in it is a convex combination of such centres.
    """
    from scipy import ndimage

    block = BLOCK_VOXELS if block is None else int(block)
    s = field.lattice_sigma()
    m = ((s > threshold) if strict else (s >= threshold)) & np.isfinite(s)
    m = ndimage.binary_dilation(m, structure=np.ones((3, 3, 3), bool))
    pad = [(0, (-n) % block) for n in m.shape]
    m = np.pad(m, pad)
    z, y, x = (n // block for n in m.shape)
    return m.reshape(z, block, y, block, x, block).any(axis=(1, 3, 5))


def _cached_blocks(field, threshold: float, strict: bool):
    """:func:`occupied_blocks` as a flat ``mi.Bool`` (x fastest) with its shape, kept like :func:`_cached_box`."""
    key = ("scan.occupied_blocks", float(threshold), bool(strict), BLOCK_VOXELS, mi.variant())
    hit = field._occ.get(key)
    if hit is None or hit[0] is not field.sigma:
        b = occupied_blocks(field, threshold, strict)
        hit = (field.sigma, (upload(b, mi.Bool, bool), b.shape))
        field._occ[key] = hit
    return hit[1]


# ----------------------------------------------------------------------------- kernels ---
def _march(field, o, d, i0, i1, t0, step, n_words, cfg, ell, blocks=None):
    """First loop: occupancy bits of every ray; returns (words, first occupied slice, lookups/ray).

    ``blocks`` (``(flat mi.Bool, (Z, Y, X))`` of :func:`occupied_blocks`, or None): a ray jumps
    over the slices inside empty blocks (their σ cannot reach the threshold: no slice there is
    occupied, and in the opacity scan an occupied run ends in one).
    """
    n = dr.width(i0)
    words = dr.zeros(mi.UInt32, n * int(n_words))
    lane = dr.arange(mi.UInt32, n)
    t0 = dr.opaque(mi.Float, t0)
    step = dr.opaque(mi.Float, step)
    ell = dr.opaque(mi.Float, ell)
    nw = dr.opaque(mi.UInt32, n_words)
    opacity = cfg.mode == "opacity"
    stop_after_run = opacity and cfg.skip_empty
    thr_sigma = dr.opaque(mi.Float, cfg.sigma_min)
    thr_A = dr.opaque(mi.Float, cfg.A_min)
    thr_a = dr.opaque(mi.Float, cfg.alpha_min)

    def cond(i, A, ever, sprev, word, first, count):
        c = i < i1
        if stop_after_run:  # Eq. 10 allows a single occupied run per ray
            c &= ~(ever & ~sprev)
        return c

    if blocks is not None:
        bocc, (bz, by, bx) = blocks
        bsize = field.lattice_voxel_size * BLOCK_VOXELS  # world x, y, z
        blo = mi.ScalarPoint3f(np.asarray(field.bbox_min, np.float64).tolist())
        bcell = mi.ScalarVector3f(bsize.tolist())
        binv = mi.ScalarVector3f((1.0 / bsize).tolist())
        bmax = mi.ScalarVector3f(bx - 1, by - 1, bz - 1)
        d_pos = d > 0.0
        d_ok = dr.abs(d) > 1e-12
        d_safe = dr.select(d_ok, d, 1.0)
        inv_step = dr.rcp(step)

    def body(i, A, ever, sprev, word, first, count):
        t = t0 + (mi.Float(i) + 0.5) * step
        p = o + d * t
        i_next = i + 1
        if blocks is not None:
            q = dr.clip(dr.floor((p - blo) * binv), 0.0, bmax)
            bidx = mi.UInt32(q.z) * (by * bx) + mi.UInt32(q.y) * bx + mi.UInt32(q.x)
            live = dr.gather(mi.Bool, bocc, bidx)
            # the first slice past the block's exit face (a thousandth of a step early: never
            # past a slice of the next block)
            bound = blo + (q + dr.select(d_pos, 1.0, 0.0)) * bcell
            t_exit = dr.min(dr.select(d_ok, (bound - o) / d_safe, dr.inf))
            k = dr.floor((t_exit - t0) * inv_step - 0.5 - 1e-3) + 1.0
            k = dr.select(dr.isfinite(k), dr.maximum(k, mi.Float(i_next)), mi.Float(i1))
            i_next = dr.select(live, i_next, mi.UInt32(dr.minimum(k, mi.Float(i1))))
            sig = dr.select(live, field.eval_sigma(p, live), 0.0)
        else:
            live = True
            sig = field.eval_sigma(p)
        if opacity:
            a_step = 1.0 - dr.exp(-sig * step)
            A = dr.select(live, dr.clip(A + a_step * (1.0 - A), 0.0, 1.0), A)
            a_len = 1.0 - dr.exp(-sig * ell)
            s = live & dr.select(ever, sprev & (a_len > thr_a * A), A > thr_A)
        else:
            s = live & (sig >= thr_sigma)
        word = word | dr.select(s, mi.UInt32(1) << (i & 31), mi.UInt32(0))
        first = dr.select(s & (first == _NONE), i, first)
        ever = ever | s
        sprev = s
        flush = ((i_next >> 5) != (i >> 5)) | (i_next >= i1)
        if stop_after_run:
            flush |= ever & ~s
        dr.scatter(words, word, lane * nw + (i >> 5), active=flush & (word != 0))
        word = dr.select(flush, mi.UInt32(0), word)
        return i_next, A, ever, sprev, word, first, count + dr.select(live, mi.UInt32(1), mi.UInt32(0))

    state = (mi.UInt32(i0), dr.zeros(mi.Float, n), dr.zeros(mi.Bool, n), dr.zeros(mi.Bool, n),
             dr.zeros(mi.UInt32, n), dr.full(mi.UInt32, _NONE, n), dr.zeros(mi.UInt32, n))
    i, A, ever, sprev, word, first, count = dr.while_loop(state, cond, body, label="npr_mi.scan.march")
    dr.eval(words, first, count)
    return words, first, count


def _footprint(d, h, w):
    """Angle (radians, ≈ chord) between each pixel's ray and its horizontal neighbour's: the pixel
    footprint per unit depth."""
    n = h * w
    idx = dr.arange(mi.UInt32, n)
    W = dr.opaque(mi.UInt32, w)
    col = idx % W
    q = dr.select(col + 1 < W, idx + 1, dr.select(col > 0, idx - 1, idx))
    dq = dr.gather(mi.Vector3f, d, q)
    return dr.norm(d - dq)


def _classify(words, first, h, w, n_slices, n_words, gap=None, ratio=None):
    """Second loop: boundary / candidate / finalise per pixel; returns (silhouette, slice of first meeting).

    ``gap`` (mi.Float per pixel, slices, or None): a candidate whose own ray becomes occupied at
    slice ``first_p`` while it still touches the slice is kept when ``first_p − ib > gap``.
    """
    n = h * w
    idx = dr.arange(mi.UInt32, n)
    W = dr.opaque(mi.UInt32, w)
    H = dr.opaque(mi.UInt32, h)
    nw = dr.opaque(mi.UInt32, n_words)
    ns = dr.opaque(mi.UInt32, n_slices)
    row, col = idx // W, idx % W
    nbrs = [(idx - W, row > 0), (idx + W, row + 1 < H), (idx - 1, col > 0), (idx + 1, col + 1 < W)]
    nbrs = [(dr.select(v, q, 0), v) for q, v in nbrs]
    first_p = dr.gather(mi.UInt32, first, idx)
    fn = [dr.select(v, dr.gather(mi.UInt32, first, q, v), _NONE) for q, v in nbrs]
    start = dr.minimum(dr.minimum(fn[0], fn[1]), dr.minimum(fn[2], fn[3]))
    if gap is not None:
        # the slope of p's own surface: towards the neighbour opposite the nearest one (the occluder)
        opp = dr.select(fn[0] == start, fn[1], dr.select(fn[1] == start, fn[0],
                        dr.select(fn[2] == start, fn[3], fn[2])))
        # (an empty one: p is on the rim of the outline, whose line the pixel outside already holds)
        slope = dr.select(opp != _NONE, dr.abs(mi.Float(opp) - mi.Float(first_p)), dr.inf)
        gap = dr.maximum(gap, dr.opaque(mi.Float, 0.0 if ratio is None else float(ratio)) * slope)
    stop = dr.minimum(dr.select(first_p == _NONE, ns, first_p + 1), ns)

    def cond(i, cand, final, ib):
        return (i < stop) & ~final

    def body(i, cand, final, ib):
        touch = dr.zeros(mi.Bool, n)
        wi = i >> 5
        bit = mi.UInt32(1) << (i & 31)
        for q, v in nbrs:
            touch |= (dr.gather(mi.UInt32, words, q * nw + wi, v) & bit) != 0
        fin = cand & ~touch
        if gap is not None:  # covered while touching, but far behind the depth it was met at
            fin |= cand & touch & (i == first_p) & (mi.Float(i - ib) > gap)
        new = ~cand & touch & (i < first_p)
        ib = dr.select(new, i, ib)
        return i + 1, (cand | new) & ~fin, final | fin, ib

    state = (mi.UInt32(start), dr.zeros(mi.Bool, n), dr.zeros(mi.Bool, n), dr.zeros(mi.UInt32, n))
    i, cand, final, ib = dr.while_loop(state, cond, body, label="npr_mi.scan.classify")
    final = final | (cand & (first_p == _NONE))
    dr.eval(final, ib)
    return final, ib


# ----------------------------------------------------------------------------- API ---
def scan(field, camera_or_sensor, mode: str | None = None, sigma_min: float | None = None,
         A_min: float | None = None, alpha_min: float | None = None, step: float | None = None,
         n_slices: int | None = None, alpha_length: float | str | None = None,
         sigma_eps: float | None = None, skip_empty: bool | None = None,
         config: ScanConfig | None = None) -> ScanResult:
    """Silhouettes of a density field seen from one camera, by slicing it in depth.

    Every keyword left at None takes its :class:`ScanConfig` default (the one
    place the defaults are written).

    Parameters
    ----------
    field : npr_mi.field.Field
        The density field (σ per world unit).
    camera_or_sensor : npr_mi.data.cameras.Camera or mi.Sensor
        The view (a pinhole camera; one ray through each pixel centre).
    mode : {"opacity", "sigma"}
        Accumulated-opacity slicing (Eq. 7–10) or density slicing (Eq. 6).
    sigma_min : float
        Density threshold of ``mode="sigma"`` (per world unit; default
        :data:`SIGMA_MIN_REF` in reference units of the field's box, see :func:`resolve_config`).
    A_min : float
        Accumulated opacity at which a ray first counts as occupied, in [0, 1].
    alpha_min : float
        The ray stays occupied while ``α > alpha_min · A``.
    step : float, optional
        Slice spacing (world units).  Default: half the smallest voxel size.
    n_slices : int, optional
        Instead of ``step``: this many slices across the occupied depth interval of the view.
    alpha_length : float, "step" or None
        Slab thickness of ``α`` in the continuation test (see module notes); default one voxel.
    sigma_eps : float
        Densities (per world unit) at or below this bound no work in the opacity scan
        (default :data:`SIGMA_EPS_REF` in reference units of the field's box).
    skip_empty : bool
        False: the fixed full-box sweep (a baseline; same result, more lookups).
    config : ScanConfig, optional
        All of the above at once (overrides the keywords).

    Returns
    -------
    ScanResult
        Silhouette map and the depth of each silhouette point (plus coverage and statistics).
    """
    if config is None:
        num = lambda x: None if x is None else float(x)  # noqa: E731
        given = dict(mode=mode, sigma_min=num(sigma_min), A_min=num(A_min), alpha_min=num(alpha_min), step=step,
                     n_slices=n_slices, alpha_length=alpha_length, sigma_eps=num(sigma_eps),
                     skip_empty=None if skip_empty is None else bool(skip_empty))
        config = ScanConfig(**{k: v for k, v in given.items() if v is not None})
    cfg = resolve_config(config.validate(), field)
    o, d, h, w = _view_rays(camera_or_sensor)
    n = h * w
    vox = float(np.min(field.lattice_voxel_size))
    if not cfg.skip_empty:
        box = (field.bbox_min, field.bbox_max)
    elif cfg.mode == "sigma":
        box = _cached_box(field, cfg.sigma_min, False)
    else:
        box = _cached_box(field, cfg.sigma_eps, True)
    base_step = cfg.step if cfg.step is not None else 0.5 * vox
    # the view's depth extent of the whole box (for the statistics) and of the occupied box,
    # reduced on the device: (entry min, exit max, any hit) of each
    full_n, full_f, full_hit = ray_box(field.bbox_min, field.bbox_max, o, d)
    ext = [dr.min(dr.select(full_hit, full_n, dr.inf)), dr.max(dr.select(full_hit, full_f, -dr.inf))]
    if box is not None:
        tn, tf, hit = ray_box(box[0], box[1], o, d)
        ext += [dr.min(dr.select(hit, tn, dr.inf)), dr.max(dr.select(hit, tf, -dr.inf))]
    dr.eval(*ext)
    ext = [float(np.asarray(e).reshape(-1)[0]) for e in ext]
    full_lo, full_hi = ext[0], ext[1]

    def full_box_lookups(stp):
        if not full_hi > full_lo:
            return 0
        return int(n * np.ceil((full_hi - full_lo) / stp))

    empty = box is None or not ext[3] > ext[2]
    zeros_b = np.zeros((h, w), bool)
    zeros_f = np.zeros((h, w), np.float32)
    if empty:  # nothing can be occupied in this view: no slice, no lookup
        return ScanResult(zeros_b, zeros_f, zeros_f.copy(), zeros_b.copy(), float(base_step), 0, (0.0, 0.0), 0,
                          full_box_lookups(base_step), cfg.to_dict())
    t_lo, t_hi = ext[2], ext[3]
    if cfg.n_slices is not None:
        n_sl = int(cfg.n_slices)
        stp = max(t_hi - t_lo, 1e-6 * max(t_hi, 1.0)) / n_sl
    else:
        # slices on a lattice fixed by the camera (t = (k + ½)·step), whatever range is skipped
        stp = float(base_step)
        t_lo = float(np.floor(t_lo / stp) * stp)
        n_sl = max(int(np.ceil((t_hi - t_lo) / stp)), 1)
    if cfg.alpha_length is None:
        ell = vox
    elif cfg.alpha_length == "step":
        ell = stp
    else:
        ell = float(cfg.alpha_length)
    n_words = (n_sl + 31) // 32
    if n * n_words > 2 ** 28:  # 1 GiB
        raise ValueError(f"n_slices/step: {n_sl} slices over {h}x{w} pixels need {n * n_words * 4 / 2**30:.1f} GiB "
                         f"of occupancy bits; use a larger step")
    nsl_f = dr.opaque(mi.Float, n_sl)
    if cfg.skip_empty:
        # per-ray slice range: slices whose sample t_i = t_lo + (i + ½)·step lies inside the box
        inv = dr.opaque(mi.Float, 1.0 / stp)
        lo_o = dr.opaque(mi.Float, t_lo)
        i0f = dr.clip(dr.ceil((tn - lo_o) * inv - 0.5), 0.0, nsl_f)
        i1f = dr.clip(dr.floor((tf - lo_o) * inv - 0.5) + 1.0, 0.0, nsl_f)
        i0_d = mi.UInt32(i0f)
        i1_d = dr.select(hit, mi.UInt32(dr.maximum(i1f, i0f)), i0_d)
    else:  # the baseline: every ray through every slice
        i0_d = dr.zeros(mi.UInt32, n)
        i1_d = mi.UInt32(nsl_f) + dr.zeros(mi.UInt32, n)
    blocks = None
    if cfg.skip_empty:
        blocks = _cached_blocks(field, cfg.sigma_min, False) if cfg.mode == "sigma" else \
            _cached_blocks(field, cfg.sigma_eps, True)
    words, first, count = _march(field, o, d, i0_d, i1_d, t_lo, stp, n_words, cfg, ell, blocks)
    gap = None
    if cfg.jump is not None:
        # the jump in slices at each pixel's own first surface t_first: jump · t_first · footprint / step
        t_first = dr.opaque(mi.Float, t_lo) + (mi.Float(first) + 0.5) * dr.opaque(mi.Float, stp)
        gap = dr.maximum(dr.opaque(mi.Float, float(cfg.jump) / stp) * t_first * _footprint(d, h, w),
                         dr.opaque(mi.Float, float(cfg.jump_voxels) * vox / stp))
    final, ib = _classify(words, first, h, w, n_sl, n_words, gap, cfg.jump_ratio)
    total = dr.sum(count)
    dr.eval(total)

    sil = np.asarray(final, dtype=bool).reshape(h, w)
    ib = np.asarray(ib, dtype=np.float64).reshape(h, w)
    first_np = np.asarray(first, dtype=np.uint32).reshape(h, w)
    occ = first_np != _NONE
    depth = np.where(sil, t_lo + (ib + 0.5) * stp, 0.0).astype(np.float32)
    surf = np.where(occ, t_lo + (first_np.astype(np.float64) + 0.5) * stp, 0.0).astype(np.float32)
    lookups = int(np.asarray(total, dtype=np.uint64).reshape(-1)[0])
    return ScanResult(sil, depth, surf, occ, float(stp), int(n_sl), (t_lo, t_lo + n_sl * stp), lookups,
                      full_box_lookups(stp), cfg.to_dict())
