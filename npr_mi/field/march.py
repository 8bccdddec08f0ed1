"""AOV rendering of a :class:`~npr_mi.field.grid.Field`: one ray-marching kernel, arrays in and out.

(Above 400 lines on purpose: the AOV conventions below, the one kernel with its occupancy
skipping and symbolic branches, and the camera rays it is checked against are read together.)

API summary
-----------
``render_aovs(field, camera, aovs=AOVS, step=None, spp=1, seed=0, skip_empty=True,
normals="auto", jitter=None, normal_opacity=0.15) -> dict[str, np.ndarray]``
    Render the requested AOVs of ``field`` seen by ``camera``
    (:class:`npr_mi.data.cameras.Camera`).  Returns float32 arrays:
    ``albedo`` (H, W, 3), ``normal`` (H, W, 3), ``depth`` (H, W),
    ``roughness`` (H, W), ``opacity`` (H, W) — only the keys asked for.
``march(field, o, d, aovs, step=None, tmax=None, offset=0.5, skip_empty=True,
normals="auto", active=True, max_iterations=None, normal_opacity=0.15) -> dict[str, Dr.Jit array]``
    The kernel on Dr.Jit rays: raw, *unnormalised* sums ``weight`` (= opacity)
    and ``depth``/``albedo``/``roughness`` (Σ wᵢ·xᵢ), ``normal`` (the normal where the
    opacity reaches ``normal_opacity``, times the opacity).
``resolve(raw, d, aovs) -> dict[str, Dr.Jit array]``
    Raw sums → AOV values with the conventions below (used per sample by the
    ``field_aov`` plugin and per pixel by :func:`render_aovs`).
``camera_rays(camera, spp=1, seed=0, jitter=False) -> (o, d, offset)``
    A camera's rays as Dr.Jit arrays (e.g. to differentiate :func:`march`).
``parse_aovs(aovs) -> tuple[str, ...]``, ``aov_channel_names(aovs)``,
``split_channels(image, aovs, offset)``
    AOV lists ("albedo,depth" or a sequence) and Mitsuba film channels.

Both :func:`render_aovs` and ``plugins/field_aov.py`` call :func:`march` and
:func:`resolve`; there is no second implementation.  :func:`march` is
differentiable: with a grad-enabled tensor bound to the field
(:meth:`Field.bind`), it passes ``max_iterations`` to the loop so that
``dr.backward`` works through it (the fitting integrator differentiates the same
quadrature by radiative backpropagation instead).

Model
-----
The emission–absorption quadrature of :mod:`npr_mi.field.quadrature`, shared
with the fitting integrator: each ray is clipped to the field's box,
``[t₀, t₁]``, and cut into ``n = max(1, ⌈(t₁ − t₀) / step⌉)`` equal segments of
length ``δ = (t₁ − t₀) / n ≤ step``.  Segment ``k`` reads σ at
``t₀ + (k + offset)·δ`` and is treated as homogeneous:
``αₖ = 1 − exp(−σₖδ)``, ``wₖ = Tₖ·αₖ``, ``Tₖ₊₁ = Tₖ·exp(−σₖδ)``.  Marching
stops once ``T < 1e-3`` (:data:`~npr_mi.field.quadrature.T_MIN`) or the ray leaves the box.  Samples in
unoccupied cells of ``field.occupancy`` are skipped (the ray jumps to the
first lattice sample past the cell, keeping the sample lattice).  A symbolic
``dr.while_loop`` runs the march; ``step`` enters as an opaque value (no
recompilation for a new step).  Only the lookups an AOV needs are traced: a
depth- or opacity-only request reads σ alone (``Field.lookups`` counts them);
σ is read only for samples in occupied cells and albedo, roughness and normals
only for samples with non-zero weight, each behind a symbolic ``dr.if_stmt``
so that SIMD packets with no such lane skip the lookup altogether (a 3–4×
saving at 256², see ``benchmarks/field_aov.py``).

Conventions
-----------
opacity
    ``Σ wₖ = 1 − T`` in [0, 1]; 0 for rays that miss the box.
depth
    Expected termination distance *along the ray* (from the ray origin, unit
    direction), normalised by opacity: ``Σ wₖ tₖ / Σ wₖ``.  Within a segment the
    termination point is the exact mean for homogeneous σ,
    ``tₖ = t₀ + kδ + δ·h(σδ)`` with ``h(x) = 1/x − 1/(eˣ − 1)`` (h → ½ for thin
    media, → 1/(σδ) for opaque ones), which removes the half-step bias of
    midpoint depth at hard surfaces.  Chosen over the median (T = ½) crossing
    because it is smooth and differentiable in σ and, normalised by opacity,
    gives silhouette pixels their surface's depth instead of a blend with the
    background.
normal
    World space, unit length, facing the camera (``n·d <= 0``).  By default
    (``normals="auto"``) the normal grid when the field has one (every fit), else the
    gradient of the cubic B-spline of σ, ``n = −∇σ/|∇σ|``; ``"gradient"`` takes the exact
    trilinear gradient (faster, coarser; see :mod:`npr_mi.field.normals`).  From the
    normal grid, a ray's normal is the grid's where the ray enters the surface: at the
    point ``t_q`` where its opacity first reaches ``q`` (``normal_opacity``, default
    :data:`NORMAL_OPACITY` = 0.15; exact within the homogeneous segment,
    ``t_q = t + ln(T/(1 − q))/σ``).  Rays whose opacity stays below ``q``, every ray with
    ``normal_opacity=None`` and σ-gradient normals take ``normalize(Σ wₖ nₖ)``, the
    opacity-weighted mean of the samples' normals.  Samples with ∇σ = 0 add nothing, and
    where the sum vanishes (constant-density fog) the normal is ``−d``, the direction to
    the camera.  A background pixel's normal is (0, 0, 0).

    Why the entry point and not the weighted mean: a fitted field's surface is a shell
    a few voxels thick, and its normal grid (the gradient of its blurred occupancy) is right
    where rays enter it and drifts inside it.  The mean over a ray's samples mixes the inside
    in, most at grazing rays, whose path through the shell is long: near the outline the
    mean normals lean away from the camera (spot's outermost pixel ring: facing
    ``n·(−d)`` 0.11 against the mesh's 0.23).  On the default fits of the tuning scenes
    spot / fandisk / primitives / bricks the mean is 5.03° / 10.03° / 5.46° / 24.37° off
    the mesh normals and the normal at ``q = 0.15`` 3.20° / 9.16° / 3.72° / 24.53°
    (``benchmarks/normal_opacity.py``, which also holds the scenes not tuned on).  The
    gradient of σ itself is another matter: it is noisy where σ is low, in the shell's
    outer voxels, and its mean over the shell is the better estimate (on spot's fit, cubic
    normals 9.71° as the mean, 9.90° at ``q = 0.15``; on a voxelised sphere 2.90° against
    4.67°), so σ-gradient normals keep the mean.
albedo, roughness
    ``Σ wₖ xₖ / Σ wₖ`` (unpremultiplied).
background
    Where opacity <= 1e-6 (:data:`BG_OPACITY`): opacity 0, depth 0, normal
    (0, 0, 0), albedo 0, roughness 0.  Every output is finite, always.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from .normals import NORMAL_MODES, eval_normal_valid, face_forward, resolve_mode, safe_normalize
from .quadrature import T_MIN, absorb, sample_distance, sample_offset, segments

#: AOV names in their canonical order.
AOVS = ("albedo", "depth", "normal", "roughness", "opacity")

#: Film channel suffixes of each AOV (Mitsuba's ``aov`` integrator style).
AOV_CHANNELS = {"albedo": ("R", "G", "B"), "depth": ("T",), "normal": ("X", "Y", "Z"),
                "roughness": ("T",), "opacity": ("T",)}

#: Pixels with opacity at or below this are background.
BG_OPACITY = 1e-6

#: Opacity along a ray at which its normal is read (the surface's entry, see the conventions).
NORMAL_OPACITY = 0.15

#: Largest number of segments a ray may be cut into (guards absurd steps).
MAX_SEGMENTS = 1 << 20


def parse_aovs(aovs) -> tuple[str, ...]:
    """Validated AOV names from ``"albedo,depth"`` or a sequence (order kept, duplicates dropped)."""
    if isinstance(aovs, str):
        names = [a.strip() for a in aovs.split(",")]
    else:
        try:
            names = [str(a).strip() for a in aovs]
        except TypeError:
            raise ValueError(f"aovs: expected a comma-separated string or a sequence, got {aovs!r}")
    names = [a for a in names if a]
    if not names:
        raise ValueError("aovs: at least one AOV is required "
                         f"(choose from {', '.join(AOVS)})")
    out = []
    for a in names:
        if a not in AOVS:
            raise ValueError(f"aovs: unknown AOV {a!r} (choose from {', '.join(AOVS)})")
        if a not in out:
            out.append(a)
    return tuple(out)


def aov_channel_names(aovs) -> list[str]:
    """Film channel names of the AOVs, e.g. ``['depth.T', 'normal.X', 'normal.Y', 'normal.Z']``."""
    return [f"{a}.{c}" for a in parse_aovs(aovs) for c in AOV_CHANNELS[a]]


def split_channels(image, aovs, offset: int = 4) -> dict[str, np.ndarray]:
    """Split a developed film ``(H, W, C)`` into AOV arrays (channels after the first ``offset``).

    ``mi.render`` with an ``rgba`` film returns R, G, B, A and then the AOV
    channels in the order of :func:`aov_channel_names`.
    """
    img = np.asarray(image, dtype=np.float32)
    names = parse_aovs(aovs)
    need = offset + sum(len(AOV_CHANNELS[a]) for a in names)
    if img.ndim != 3 or img.shape[-1] < need:
        raise ValueError(f"image: expected (H, W, >= {need}) channels, got shape {img.shape}")
    out, c = {}, offset
    for a in names:
        k = len(AOV_CHANNELS[a])
        v = img[..., c:c + k]
        out[a] = np.ascontiguousarray(v[..., 0] if k == 1 else v)
        c += k
    return out


def default_step(field) -> float:
    """Default march step: half the smallest σ voxel side."""
    return 0.5 * float(np.min(field.voxel_size))


def check_step(field, step) -> float:
    """Validated step (``None`` → :func:`default_step`)."""
    if step is None:
        return default_step(field)
    try:
        step = float(step)
    except (TypeError, ValueError):
        raise ValueError(f"step: expected a number, got {step!r}")
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f"step: must be finite and > 0, got {step}")
    if field.diagonal / step > MAX_SEGMENTS:
        raise ValueError(f"step: {step} is too small for a box of diagonal {field.diagonal:.3g} "
                         f"(more than {MAX_SEGMENTS} segments per ray)")
    return step


def _segment_mean(tau: mi.Float) -> mi.Float:
    """h(τ) = 1/τ − 1/(e^τ − 1): mean termination point in a homogeneous segment, in segment lengths."""
    small = tau < 0.1
    large = tau > 60.0
    x = dr.clip(tau, 0.1, 60.0)
    mid = dr.rcp(x) - dr.rcp(dr.exp(x) - 1.0)
    ts = dr.minimum(tau, 0.1)
    series = 0.5 - ts * (1.0 / 12.0) + ts * ts * ts * (1.0 / 720.0)
    far = dr.rcp(dr.fmax(tau, 60.0))
    return dr.select(small, series, dr.select(large, far, mid))


def _grad_enabled(field, names) -> bool:
    for n in names:
        tex = field.texture(n)
        if tex is not None and dr.grad_enabled(tex.tensor()):
            return True
    return False


def check_normal_opacity(q) -> float | None:
    """Validated ``normal_opacity``: ``None`` (the weighted mean) or a level in (0, 1)."""
    if q is None:
        return None
    try:
        q = float(q)
    except (TypeError, ValueError):
        raise ValueError(f"normal_opacity: expected a number in (0, 1) or None, got {q!r}") from None
    if not (0.0 < q < 1.0):
        raise ValueError(f"normal_opacity: must lie in (0, 1) (or be None: the weighted mean), got {q}")
    return q


def march(field, o: mi.Point3f, d: mi.Vector3f, aovs=AOVS, step=None, tmax=None, offset=0.5,
          skip_empty: bool = True, normals: str = "auto", active=True,
          max_iterations: int | None = None, count: bool = False,
          normal_opacity: float | None = NORMAL_OPACITY) -> dict:
    """March rays through ``field`` and return the raw compositing sums of the requested AOVs.

    Parameters
    ----------
    field : Field
    o, d : mi.Point3f, mi.Vector3f
        Ray origins and *unit* directions (world space).
    aovs : str or sequence
        Subset of :data:`AOVS`; only the lookups they need are traced.
    step : float, optional
        Longest segment length (world units); default half a voxel.  Passed
        to the kernel as an opaque value.
    tmax : mi.Float, optional
        Rays end here (e.g. Mitsuba's ``ray.maxt``).
    offset : float or mi.Float
        Position of the σ sample inside each segment, in [0, 1) (0.5:
        midpoint; pass a random number per ray to jitter).
    skip_empty : bool
        Skip unoccupied cells of ``field.occupancy`` (no effect without one).
    normals : {"auto", "gradient", "cubic", "grid"}
        Normal source, see :mod:`npr_mi.field.normals`.
    active : mi.Bool
        Lanes to march.
    max_iterations : int, optional
        Bound on loop iterations, needed to differentiate the loop in reverse
        mode; chosen automatically when a bound grid tensor has gradients.
    count : bool
        Also return ``iterations`` (loop iterations per ray) and ``samples``
        (σ reads per ray): the work done, independent of machine load.
    normal_opacity : float or None
        Opacity ``q`` in (0, 1) at which a ray's normal is read from the normal grid (see
        the module's conventions); ``None``: the opacity-weighted mean of its samples'
        normals (as σ-gradient normals always are).

    Returns
    -------
    dict
        ``weight`` (Σ wₖ, the opacity) always, plus for each requested AOV
        its sum Σ wₖ·xₖ: ``depth`` (mi.Float), ``normal`` (mi.Vector3f; for a ray
        that reaches ``normal_opacity``, its normal there times its opacity),
        ``albedo`` (mi.Color3f), ``roughness`` (mi.Float).
    """
    names = parse_aovs(aovs)
    step = check_step(field, step)
    q_n = check_normal_opacity(normal_opacity)
    want_d, want_n = "depth" in names, "normal" in names
    want_a, want_r = "albedo" in names, "roughness" in names
    mode = resolve_mode(field, normals) if want_n else None
    if mode != "grid":  # σ-gradient normals: the mean over the shell smooths a voxelised σ's gradient
        q_n = None
    if normals not in NORMAL_MODES:
        raise ValueError(f"normals: expected one of {', '.join(NORMAL_MODES)}, got {normals!r}")

    o, d = mi.Point3f(o), mi.Vector3f(d)
    t0, t1, hit = field.ray_box(o, d)
    if tmax is not None:
        t1 = dr.minimum(t1, mi.Float(tmax))
    n, delta = segments(t0, t1, hit, dr.opaque(mi.Float, step))
    off = sample_offset(offset)
    active = mi.Bool(active) & hit & (n > 0)

    occ = field.occupancy_array() if skip_empty else None
    if occ is not None:
        ro_z, ro_y, ro_x = (int(s) for s in field.occupancy.shape)
        lo = mi.ScalarPoint3f(field.bbox_min.tolist())
        cell = mi.ScalarVector3f((field.extent / np.array([ro_x, ro_y, ro_z], dtype=np.float64)).tolist())
        inv_cell = mi.ScalarVector3f((np.array([ro_x, ro_y, ro_z], dtype=np.float64) / field.extent).tolist())
        ro_max = mi.ScalarVector3f(ro_x - 1, ro_y - 1, ro_z - 1)
        d_pos = d > 0.0
        d_ok = dr.abs(d) > 1e-12
        d_safe = dr.select(d_ok, d, 1.0)

    grids = ["sigma"] + (["albedo"] if want_a else []) + (["roughness"] if want_r else []) + \
        (["normal"] if mode == "grid" else [])
    grids += ["band_" + g for g in grids if g != "roughness"]
    if max_iterations is None and _grad_enabled(field, grids):
        max_iterations = int(math.ceil(field.diagonal / step)) + 2

    # loop state: only the accumulators the request needs (an unchanged state
    # variable would also break the reverse-mode replay of the loop)
    acc = {"w": mi.Float(0.0)}
    if want_d:
        acc["d"] = mi.Float(0.0)
    if want_n:
        acc["n"] = mi.Vector3f(0.0)
        if q_n is not None:
            acc["n_q"] = mi.Vector3f(0.0)  # the normal where the opacity reaches q_n
            acc["hit_q"] = mi.Bool(False)
            acc["ok_q"] = mi.Bool(False)
    if want_a:
        acc["a"] = mi.Color3f(0.0)
    if want_r:
        acc["r"] = mi.Float(0.0)
    if count:
        acc["iterations"] = mi.Float(0.0)
        acc["samples"] = mi.Float(0.0)

    differentiable = max_iterations is not None

    def _branch(mask, fn, zero, p):
        """``fn(p, mask)`` where ``mask``; a symbolic if (packets with no active lane skip the
        work) unless the loop is differentiated, where a masked evaluation is used."""
        if differentiable:
            return fn(p, mask)
        return dr.if_stmt(args=(p, mask), cond=mask, true_fn=fn, false_fn=zero)

    def cond(k, T, acc):
        return active & (k < n) & (T > T_MIN)

    def body(k, T, acc):
        acc = dict(acc)
        live = active & (k < n) & (T > T_MIN)
        t_s = sample_distance(t0, k, off, delta)
        p = dr.fma(d, t_s, o)
        k_next = k + 1.0
        if occ is not None:
            q = dr.clip(dr.floor((p - lo) * inv_cell), 0.0, ro_max)
            idx = mi.UInt32(q.z) * (ro_y * ro_x) + mi.UInt32(q.y) * ro_x + mi.UInt32(q.x)
            occupied = dr.gather(mi.Bool, occ, idx, live)
            # leave the cell: distance to its exit face along each axis, then the
            # first lattice sample past it
            bound = lo + (q + dr.select(d_pos, 1.0, 0.0)) * cell
            t_ax = dr.select(d_ok, (bound - o) / d_safe, dr.inf)
            t_exit = dr.min(t_ax)
            k_skip = dr.ceil((t_exit - t0) / dr.maximum(delta, 1e-30) - off)
            k_skip = dr.select(dr.isfinite(k_skip), dr.maximum(k_skip, k_next), n)
            k_next = dr.select(occupied, k_next, k_skip)
            live = live & occupied
        # σ (with its gradient for trilinear normals), then the other lookups only
        # where the sample has weight; a symbolic if lets whole packets skip them
        if want_n and mode == "gradient":
            sigma, g = _branch(live, lambda p, m: field.eval_sigma_grad(p, m),
                               lambda p, m: (mi.Float(0.0), mi.Vector3f(0.0)), p)
            n_k, _ = safe_normalize(-g)
        else:
            sigma = _branch(live, lambda p, m: field.eval_sigma(p, m), lambda p, m: mi.Float(0.0), p)
        tau = sigma * delta
        w, tr = absorb(T, sigma, delta)
        w = dr.select(live, w, 0.0)
        acc["w"] = acc["w"] + w
        if want_d:
            t_term = dr.fma(delta, k + _segment_mean(tau), t0)
            acc["d"] = dr.fma(w, t_term, acc["d"])
        weighted = live & (w > 0.0)
        if want_n:
            before = weighted
            if q_n is not None:
                # samples past the crossing add nothing: their normals are those of the shell's inside
                before = weighted & ~acc["hit_q"]
            if mode != "gradient":
                n_k = _branch(before, lambda p, m: eval_normal_valid(field, p, None, m, mode)[0],
                              lambda p, m: mi.Vector3f(0.0), p)
            acc["n"] = dr.fma(dr.select(before, w, 0.0), n_k, acc["n"])
            if q_n is not None:
                # the opacity reaches q_n inside this segment: T·e^(−σs) = 1 − q_n at s ≤ δ
                cross = before & (T * tr <= 1.0 - q_n)
                s_q = dr.log(dr.fmax(T, 1e-30) * (1.0 / (1.0 - q_n))) / dr.fmax(sigma, 1e-30)
                t_seg = dr.fma(delta, k, t0)
                p_q = dr.fma(d, t_seg + dr.clip(s_q, 0.0, delta), o)
                n_q, ok_q = _branch(cross, lambda p, m: eval_normal_valid(field, p, None, m, mode),
                                    lambda p, m: (mi.Vector3f(0.0), mi.Bool(False)), p_q)
                acc["n_q"] = dr.select(cross, n_q, acc["n_q"])
                acc["ok_q"] = dr.select(cross, ok_q, acc["ok_q"])  # undefined there: the mean before it
                acc["hit_q"] = acc["hit_q"] | cross
        if want_a:
            a_k = _branch(weighted, lambda p, m: field.eval_albedo(p, m), lambda p, m: mi.Color3f(0.0), p)
            acc["a"] = dr.fma(w, a_k, acc["a"])
        if want_r:
            r_k = _branch(weighted, lambda p, m: mi.Float(field.eval_roughness(p, m)),
                          lambda p, m: mi.Float(0.0), p)
            acc["r"] = dr.fma(w, r_k, acc["r"])
        T = dr.select(live, T * tr, T)
        if count:
            acc["iterations"] = acc["iterations"] + 1.0
            acc["samples"] = acc["samples"] + dr.select(live, 1.0, 0.0)
        return k_next, T, acc

    kw = {}
    if max_iterations is not None:
        kw["max_iterations"] = int(max_iterations)
    _, T, acc = dr.while_loop(state=(mi.Float(0.0), mi.Float(1.0), acc), labels=("k", "T", "acc"),
                              cond=cond, body=body, label="field_march", **kw)
    raw = {"weight": acc["w"]}
    if "hit_q" in acc:
        acc["n"] = dr.select(acc["hit_q"] & acc["ok_q"], acc["n_q"] * acc["w"], acc["n"])
    for key, name in (("d", "depth"), ("n", "normal"), ("a", "albedo"), ("r", "roughness"),
                      ("iterations", "iterations"), ("samples", "samples")):
        if key in acc:
            raw[name] = acc[key]
    return raw


def resolve(raw: dict, d: mi.Vector3f, aovs=AOVS) -> dict:
    """Turn the raw sums of :func:`march` into AOV values (see the module's conventions).

    Parameters
    ----------
    raw : dict
        Output of :func:`march` (or sums/averages of several such outputs).
    d : mi.Vector3f
        Ray directions (for the normal fallback ``−d`` and facing).
    aovs : str or sequence
        Which AOVs to return.
    """
    names = parse_aovs(aovs)
    w = dr.clip(dr.fmax(raw["weight"], 0.0), 0.0, 1.0)
    fg = w > BG_OPACITY
    inv = dr.select(fg, dr.rcp(dr.fmax(w, BG_OPACITY)), 0.0)
    out = {}
    for a in names:
        if a == "opacity":
            out[a] = dr.select(fg, w, 0.0)
        elif a == "depth":
            out[a] = dr.select(fg, dr.fmax(raw["depth"] * inv, 0.0), 0.0)
        elif a == "albedo":
            out[a] = dr.select(fg, dr.clip(raw["albedo"] * inv, 0.0, 1.0), 0.0)
        elif a == "roughness":
            out[a] = dr.select(fg, dr.clip(raw["roughness"] * inv, 0.0, 1.0), 0.0)
        elif a == "normal":
            dd, _ = safe_normalize(d, mi.Vector3f(0.0, 0.0, -1.0))
            nrm, _ = safe_normalize(raw["normal"], -dd)
            out[a] = dr.select(fg, face_forward(nrm, dd), 0.0)
    return out


def pinhole_ray(org, right, up, back, cx, cy, ifx, ify, col, row, jx=0.5, jy=0.5):
    """Origin and unit direction of the pinhole ray through pixel ``(col, row)`` at sub-pixel
    position ``(jx, jy)``: the camera centre ``org``, its axes ``right``, ``up``, ``back``
    (world, as three components each), principal point ``(cx, cy)`` and inverse focal lengths
    ``(ifx, ify)``; any of them may be opaque or per-lane values."""
    x = (mi.Float(col) + jx - cx) * ifx
    y = (cy - mi.Float(row) - jy) * ify
    d = dr.normalize(mi.Vector3f(*(right[i] * x + up[i] * y - back[i] for i in range(3))))  # |d| >= 1
    return org + dr.zeros_like(d), d


def camera_rays(camera, spp: int = 1, seed: int = 0, jitter: bool = False):
    """Dr.Jit rays of a camera: ``(o, d, offset)`` with ``H·W·spp`` lanes, pixel-major.

    The directions follow :meth:`npr_mi.data.cameras.Camera.pixel_directions`
    (the test suite checks they agree), computed in a kernel whose camera
    parameters are opaque: a new pose, field of view or image size reuses the
    compiled kernel.  ``spp == 1`` gives pixel centres; more gives random
    sub-pixel positions (``seed``).  ``offset`` is 0.5 (segment midpoints) or,
    with ``jitter``, a random ``mi.Float`` per ray for :func:`march`.
    """
    spp = int(spp)
    h, w = camera.height, camera.width
    n = h * w * spp
    op = lambda x: dr.opaque(mi.Float, float(x))  # noqa: E731
    idx = dr.arange(mi.UInt32, n)
    spp_o, w_o = dr.opaque(mi.UInt32, spp), dr.opaque(mi.UInt32, w)
    seed_o = dr.opaque(mi.UInt32, (int(seed) * 3) & 0xFFFFFFFF)
    pix = idx // spp_o
    row = pix // w_o
    col = pix - row * w_o
    if spp == 1:
        jx = jy = 0.5
    else:
        jx = mi.sample_tea_float32(idx, seed_o)
        jy = mi.sample_tea_float32(idx, seed_o + 1)
    fx = camera.focal
    fy, cx, cy = (getattr(camera, k, d) for k, d in (("fy", fx), ("cx", 0.5 * w), ("cy", 0.5 * h)))
    R = camera.c2w[:3, :3]
    axes = [[op(R[i, j]) for i in range(3)] for j in range(3)]
    c = camera.origin
    o, d = pinhole_ray(mi.Point3f(op(c[0]), op(c[1]), op(c[2])), *axes, op(cx), op(cy), op(1.0 / fx),
                       op(1.0 / fy), col, row, jx, jy)
    if not jitter:
        return o, d, 0.5
    return o, d, mi.sample_tea_float32(idx, seed_o + 2)


def render_aovs(field, camera, aovs=AOVS, step=None, spp: int = 1, seed: int = 0,
                skip_empty: bool = True, normals: str = "auto", jitter: bool | None = None,
                normal_opacity: float | None = NORMAL_OPACITY) -> dict:
    """Render AOVs of a field from a camera.

    Parameters
    ----------
    field : Field
        The field (its ``occupancy``, when present, is used for skipping).
    camera : npr_mi.data.cameras.Camera
        Pinhole camera; rays start at its centre, so depth is the distance
        from the camera centre along each pixel's ray.
    aovs : str or sequence of str
        Any of ``albedo, depth, normal, roughness, opacity``; only those are
        computed.
    step : float, optional
        Longest march segment (world units); default half a voxel.
    spp : int
        Rays per pixel.  1: the pixel centre, segment midpoints.  More:
        random sub-pixel positions and along-ray offsets (``seed``); raw sums
        are averaged per pixel before normalisation.
    seed : int
        Seed of the sub-pixel / along-ray jitter.
    skip_empty : bool
        Use the field's occupancy grid to skip empty space.
    normals : {"auto", "gradient", "cubic", "grid"}
        Normal source (see :mod:`npr_mi.field.normals`).
    jitter : bool, optional
        Random along-ray offsets; default ``spp > 1``.
    normal_opacity : float or None
        Opacity in (0, 1) along the ray at which the normal grid's normal is read (the
        surface's entry, see the module's conventions); ``None``: the opacity-weighted mean
        of the normals (as σ-gradient normals always are).

    Returns
    -------
    dict of str to np.ndarray
        float32 arrays: ``albedo``/``normal`` (H, W, 3), ``depth``,
        ``roughness``, ``opacity`` (H, W); only the requested keys.  See the
        module docstring for the conventions (background: all zeros).
    """
    names = parse_aovs(aovs)
    if isinstance(spp, bool) or int(spp) != spp or spp < 1:
        raise ValueError(f"spp: must be an integer >= 1, got {spp}")
    spp = int(spp)
    if not hasattr(camera, "pixel_directions"):
        raise ValueError(f"camera: expected an npr_mi.data.cameras.Camera, got {type(camera).__name__}")
    if normals not in NORMAL_MODES:
        raise ValueError(f"normals: expected one of {', '.join(NORMAL_MODES)}, got {normals!r}")
    check_step(field, step)
    jitter = (spp > 1) if jitter is None else bool(jitter)
    o, d, offset = camera_rays(camera, spp, seed, jitter)
    raw = march(field, o, d, names, step=step, offset=offset, skip_empty=skip_empty, normals=normals,
                normal_opacity=normal_opacity)
    if spp > 1:
        inv = 1.0 / spp
        raw = {k: dr.block_sum(v, spp) * inv for k, v in raw.items()}
        d = dr.block_sum(d, spp)
    vals = resolve(raw, d, names)
    dr.eval(vals)
    h, w = camera.height, camera.width
    out = {}
    for a in names:
        v = vals[a]
        if AOV_CHANNELS[a].__len__() == 1:
            out[a] = np.asarray(v.numpy(), dtype=np.float32).reshape(h, w)
        else:
            out[a] = np.stack([np.asarray(v[i].numpy(), dtype=np.float32) for i in range(3)],
                              axis=-1).reshape(h, w, 3)
    return out
