"""Where the time of a fit goes: per stage, compile / forward / backward / update / refresh / Python.

The default fit (:func:`npr_mi.fit.loop.fit_field`: :func:`~npr_mi.fit.loop.begin_stage`, then
:func:`~npr_mi.fit.loop.step` per iteration) is run twice in one process with ``--steps`` steps
per stage (``--full``: the preset's own iteration counts), with the library untouched — the
phases are told apart by wrapping, from here, the objects a stage holds:

* **pass A (plain)**: the fit as it runs, with Dr.Jit's kernel history on
  (``dr.JitFlag.KernelHistory``): wall seconds per step (each step waited for: a fit traces the
  next step while the last one's kernels run, so it is up to the *Python* share faster), kernel
  launches per step and the
  kernel compile time (``codegen_time + backend_time`` of every launch; with ``--cache cold``,
  the default, the kernel cache starts empty, as in a first fit);
* **pass B (attributed)**: the same steps, traced every time (``fit_field(freeze=False)``:
  the hooks below run in Python), with ``dr.JitFlag.LaunchBlocking`` and a
  ``dr.eval``/``dr.sync_thread`` at every phase boundary — ``integrator.march`` (primal:
  *forward*; adjoint: *backward*), the ray losses between them (*loss*), the grid regularisers
  and the finite check of the gradients before ``opt.step`` (*tv*, "TV+finite": full-grid passes), ``opt.step`` (*adam*), the projection and re-binding after it
  (*projection*, σ clamp and hull carve included), ``model.refresh_shadows`` (*refresh*), the
  batch draw and upload (*data*) and the stage set-up (*setup*).  Per phase it records the wall
  time and, from the kernel history, the kernels' execution, code generation and LLVM/PTX
  back-end times; *Python* is the phase's wall time not spent in any kernel or compiler.

It also measures, per stage, on one batch of the stage's rays and grids:

* **samples per ray**: a replica of the fitting integrator's sample loop (same box clip,
  segments, jitter, support range ``sample_range`` and ``T > transmittance_eps`` termination,
  σ from the field's own query) counts the samples a ray evaluates, against the chord's
  segment count (the loop's maximum without a support),
  the samples in empty space (``σ·δ < 1e-4``), outside the dilated visual hull (the carve
  mask), and the per-packet count (an LLVM loop runs a packet of ``--lanes`` rays until its
  longest ray ends);
* **lookups per sample** (``Field.lookups`` while the march is traced) and an estimate of the
  **bytes touched per step** (gathers of the ray samples, scatters of their gradients, the
  full-grid passes of Adam, TV and the projection, the shadow refresh amortised);
* a **bare Dr.Jit microbenchmark** at the final grid: the same sample positions in the march's
  order (packets of ``--lanes`` rays advancing sample by sample, packet after packet), the same number of trilinear ``mi.Texture3f.eval`` lookups
  per grid, summed (*bare forward*), and the adjoint of those lookups — eight trilinear weights
  per lookup and channel ``dr.scatter_reduce``-added into gradient buffers (*bare scatter*).
  The adjoint march re-evaluates the primal lookups, so the ratio is
  ``(forward + backward march) / (2 × bare forward + bare scatter)``: how far the march is
  from what the machine does for those lookups and scatters.

The full-schedule projection scales each stage's measured per-step phases by its iteration
count (and the shadow refreshes by their count, one per stage plus one every
``shadow_refresh`` steps of a σ stage).

Writes ``benchmarks/results/fit_profile.json`` and prints a markdown table.

Usage::

    python benchmarks/fit_profile.py [--dataset DIR] [--preset default] [--steps 30 | --full]
        [--cache cold|warm] [--threads N] [--out benchmarks/results/fit_profile.json]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PHASES = ("setup", "data", "refresh", "forward", "loss", "backward", "tv", "adam", "projection", "other")


def _default_dataset() -> str:
    cands = (str(ROOT / "out" / "data" / "spot"), str(ROOT / "out" / "demo_base" / "dataset"))
    for c in cands:
        if Path(c, "transforms_train.json").exists():
            return c
    return cands[0]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", default=_default_dataset(), help="NeRF-layout dataset folder (default: %(default)s)")
    p.add_argument("--preset", default="default")
    p.add_argument("--steps", type=int, default=30, help="steps profiled per stage (default: %(default)s)")
    p.add_argument("--full", action="store_true", help="profile the preset's full iteration counts")
    p.add_argument("--cache", choices=("cold", "warm"), default="cold",
                   help="cold: an empty Dr.Jit kernel cache (a first fit); warm: the user's cache")
    p.add_argument("--threads", type=int, default=0, help="Dr.Jit threads (0: Dr.Jit's default)")
    p.add_argument("--lanes", type=int, default=16, help="SIMD packet width assumed for the packet sample count")
    p.add_argument("--micro-reps", type=int, default=5, help="repetitions of the microbenchmark")
    p.add_argument("--skip-plain", action="store_true", help="only the attributed pass (faster)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "fit_profile.json"))
    args = p.parse_args(argv)
    if args.steps < 2:
        p.error("--steps: must be >= 2")
    if not Path(args.dataset, "transforms_train.json").exists():
        p.error(f"--dataset: {args.dataset} has no transforms_train.json")
    return args


# --------------------------------------------------------------- profiler ---
class Profiler:
    """Exclusive wall time and kernel-history totals per phase (a stack of phases)."""

    def __init__(self, dr, sync: bool):
        self.dr = dr
        self.sync = sync
        self.stack = ["other"]
        self.t = time.perf_counter()
        self.reset()

    def reset(self):
        self.acc = {ph: self._zero() for ph in PHASES}

    @staticmethod
    def _zero():
        return {"wall": 0.0, "exec": 0.0, "codegen": 0.0, "backend": 0.0, "launches": 0, "other_ops": 0,
                "compiled": 0, "disk_hits": 0, "elements": 0}

    def _close(self):
        dr = self.dr
        if self.sync:
            dr.sync_thread()
        now = time.perf_counter()
        a = self.acc[self.stack[-1]]
        a["wall"] += now - self.t
        for h in dr.kernel_history():
            ex = float(h.get("execution_time", 0.0)) * 1e-3
            a["exec"] += ex
            if h["type"] == dr.KernelType.JIT:
                a["launches"] += 1
                a["codegen"] += float(h.get("codegen_time", 0.0)) * 1e-3
                a["backend"] += float(h.get("backend_time", 0.0)) * 1e-3
                a["compiled"] += int(not h.get("cache_hit", 0) and not h.get("cache_disk", 0))
                a["disk_hits"] += int(not h.get("cache_hit", 0) and bool(h.get("cache_disk", 0)))
                a["elements"] += int(h.get("size", 0))
            else:
                a["other_ops"] += 1
        self.t = time.perf_counter()

    def push(self, phase):
        self._close()
        self.stack.append(phase)

    def pop(self):
        self._close()
        self.stack.pop()


def _grads(dr, opt):
    return [dr.grad(opt[k]) for k in opt.keys()]


def install_hooks(loop, prof: Profiler, attribute: bool, record: dict, on_stage_end=None):
    """Wrap loop.begin_stage / loop.step (module globals read by fit_field) and the stage's objects.

    ``on_stage_end(st)`` runs after the last step of each stage, outside the accounting.
    """
    dr = prof.dr
    orig_begin, orig_step = loop.begin_stage, loop.step
    cur = {"st": None}

    def begin_stage(index, *a, **kw):
        from npr_mi.field.shading_model import ShadingModel

        for m in list(a) + list(kw.values()):
            if isinstance(m, ShadingModel):
                _wrap_refresh(m)
        prof.push("setup")
        st, params = orig_begin(index, *a, **kw)
        prof.pop()
        cur["st"] = st
        if attribute:
            _wrap_stage(st)
        from npr_mi.utils import grid_text

        shape = tuple(params["sigma"].shape)[2::-1]  # (X, Y, Z) voxels of the dense grids
        label = grid_text(st.resolution, shape) + ("" if st.kind == "grid" else " " + st.kind)
        record["stages"].append({"index": st.index, "resolution": st.resolution, "refine": st.refine,
                                 "kind": st.kind, "label": label,
                                 "iterations": st.iterations, "setup": dict(prof.acc["setup"]),
                                 "setup_refresh": dict(prof.acc["refresh"]), "steps": [], "stage_obj": st})
        prof.reset()
        return st, params

    def _wrap_refresh(model):
        if getattr(model.refresh_shadows, "_profiled", False):
            return
        orig = model.refresh_shadows

        def refresh(*a, **kw):
            prof.push("refresh")
            r = orig(*a, **kw)
            prof.pop()
            return r
        refresh._profiled = True
        model.refresh_shadows = refresh

    def _wrap_stage(st):
        integ, opt = st.integrator, st.opt
        if not getattr(integ.march, "_profiled", False):
            orig_march = type(integ).march

            def march(mode, *a, **kw):
                primal = mode == dr.ADMode.Primal
                prof.push("forward" if primal else "backward")
                r = orig_march(integ, mode, *a, **kw)
                if primal:
                    dr.eval(r)
                else:
                    dr.eval(_grads(dr, cur["st"].opt))
                prof.pop()
                # what follows the primal march is the loss, what follows the adjoint the regularisers
                prof.stack[-1] = "loss" if primal else "tv"
                return r
            march._profiled = True
            integ.march = march
        orig_opt_step = opt.step

        def opt_step(*a, **kw):
            dr.eval(_grads(dr, opt))
            prof._close()  # the regularisers' kernels (and the finite check) end here
            prof.stack[-1] = "adam"
            prof.push("adam")
            r = orig_opt_step(*a, **kw)
            dr.eval([opt[k] for k in opt.keys()])
            prof.pop()
            prof.stack[-1] = "projection"
            return r
        opt.step = opt_step
        if not getattr(st.rays.batch, "_profiled", False):
            orig_batch = st.rays.batch

            def batch(*a, **kw):
                r = orig_batch(*a, **kw)
                dr.eval(r)
                return r
            batch._profiled = True
            st.rays.batch = batch

    def step(st, it):
        prof.push("data")
        r = orig_step(st, it)
        if not attribute:
            # the step reads nothing back and returns at once; its wall ends with its kernels
            # (a fit overlaps the next step's tracing with them, and runs up to 'python' faster)
            dr.sync_thread()
        prof.pop()
        record["stages"][-1]["steps"].append({k: dict(v) for k, v in prof.acc.items() if k != "setup"})
        prof.reset()
        if on_stage_end is not None and it == st.iterations - 1:
            on_stage_end(st)
            dr.kernel_history_clear()
            prof.t = time.perf_counter()
        return r

    loop.begin_stage, loop.step = begin_stage, step

    def restore():
        loop.begin_stage, loop.step = orig_begin, orig_step
    return restore


# ---------------------------------------------------------- sample counts ---
def sample_stats(st, o, d, jitter, lanes: int):
    """Replica of the fitting integrator's sample loop on one batch: counts per ray (numpy)."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    from npr_mi.field.grid import ray_box
    from npr_mi.field.quadrature import absorb, sample_distance, sample_offset, segments

    integ, model = st.integrator, st.model
    field = model.field
    carve_tex = None
    if st.carve is not None:
        carve_tex = mi.Texture3f(st.carve, use_accel=False, filter_mode=dr.FilterMode.Nearest,
                                 wrap_mode=dr.WrapMode.Clamp)
    eps = float(integ.transmittance_eps)

    def count(o, d, jitter):
        t0, t1, hit = ray_box(model.bbox_min, model.bbox_max, o, d)
        n, delta = segments(t0, t1, hit, dr.opaque(mi.Float, integ.step_size()))
        off = sample_offset(jitter)
        k_lo, k_hi = integ.sample_range(o, d, jitter)  # the march visits [k_lo, k_hi) only
        k_hi = dr.minimum(k_hi, n)

        def cond(active, k, T, empty, outside):
            return active

        def body(active, k, T, empty, outside):
            p = dr.fma(d, sample_distance(t0, k, off, delta), o)
            sigma = field.eval_sigma(p, active)
            empty += dr.select(sigma * delta < 1e-4, 1.0, 0.0)
            if carve_tex is not None:
                outside += dr.select(carve_tex.eval(field.to_local(p), active=active)[0] < 0.5, 1.0, 0.0)
            _, tr = absorb(T, sigma, delta)
            T *= tr
            k += 1.0
            active &= (k < k_hi) & (T > eps)
            return active, k, T, empty, outside

        state = (mi.Bool(hit & (n > 0) & (k_lo < k_hi)), mi.Float(k_lo), mi.Float(1.0), mi.Float(0.0),
                 mi.Float(0.0))
        _, k, _, empty, outside = dr.while_loop(state, cond, body, label="profile_samples")
        return t0 + k_lo * delta, delta, n, dr.fmax(k - k_lo, 0.0), empty, outside

    with dr.suspend_grad():
        res = count(o, d, jitter)
        dr.eval(res)
    t0, delta, n, k, empty, outside = (np.asarray(r, np.float64) for r in res)
    B = len(k)
    pad = (-B) % lanes
    kp = np.concatenate([k, np.zeros(pad)]).reshape(-1, lanes)
    return {
        "rays": int(B),
        "samples_per_ray_evaluated": float(k.mean()),
        "samples_per_ray_max_chord": float(n.mean()),
        "samples_per_ray_batch_max": float(n.max()),
        "samples_per_ray_packet": float(kp.max(axis=1).repeat(lanes)[:B].mean()),
        "packet_lanes": lanes,
        "empty_fraction": float(empty.sum() / max(k.sum(), 1)),
        "outside_hull_fraction": float(outside.sum() / max(k.sum(), 1)) if st.carve is not None else None,
        "terminated_early_fraction": float(np.mean(k < n)),
        "_t0": t0, "_delta": delta, "_k": k,
    }


def sample_positions(o, d, jit, stats, lanes: int):
    """World positions of every evaluated sample of the batch (numpy (N, 3), ray order)."""
    import numpy as np

    from npr_mi.field.quadrature import MAX_OFFSET

    k = stats["_k"].astype(np.int64)
    ray = np.repeat(np.arange(len(k)), k)
    first = np.concatenate([[0], np.cumsum(k)[:-1]])
    idx = np.arange(len(ray)) - first[ray]
    off = np.clip(jit, 0.0, MAX_OFFSET)[ray]
    t = stats["_t0"][ray] + (idx + off) * stats["_delta"][ray]
    pts = o[ray] + t[:, None] * d[ray]
    # the march's access order: a packet of ``lanes`` consecutive rays advances sample by sample
    # (lanes hold different rays, and a packet walks its rays to the end before the next one)
    order = np.lexsort((ray, idx, ray // lanes))
    return pts[order].astype(np.float32)


# -------------------------------------------------------- microbenchmark ---
def microbench(st, pts, lookups: dict, shadow_lookups: int, reps: int):
    """Bare trilinear lookups + gradient scatter-adds at ``pts`` on grids of the stage's size."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    from npr_mi.jit import aligned

    field = st.model.field
    R = st.resolution
    rng = np.random.default_rng(0)
    lo, ext = field.bbox_min, field.bbox_max - field.bbox_min
    u_np = ((pts - lo) / ext).astype(np.float32)
    u = mi.Point3f(*[mi.Float(aligned(u_np[:, a])) for a in range(3)])
    h = 1.0 / R
    offsets = [(0, 0, 0)] + [tuple(s * h * (a == b) for b in range(3)) for a in range(3) for s in (1, -1)]
    chans = {"sigma": 1, "albedo": 3, "roughness": 1, "normal": 3}
    tens = {}
    for name, c in lookups.items():
        if c > 0:
            tens[name] = mi.TensorXf(aligned(rng.random((R, R, R, chans[name]), dtype=np.float32)))
    shadow = mi.Texture3f(mi.TensorXf(aligned(rng.random((min(R, st.cfg.light_grid_res),) * 3 + (1,),
                                                         dtype=np.float32))), use_accel=False)

    texs = {name: mi.Texture3f(t, use_accel=False, filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
            for name, t in tens.items()}

    def lookups_sum():
        acc = mi.Float(0.0)
        for name, c in lookups.items():
            if name not in texs:
                continue
            for j in range(c):
                off = offsets[j % len(offsets)]
                v = texs[name].eval(u + mi.Vector3f(*off))
                for ch in v:
                    acc += ch
        for _ in range(shadow_lookups):
            acc += shadow.eval(u)[0]
        return acc

    def scatter_grads():
        """The adjoint of every lookup: 8 trilinear weights × channels scatter-added into a gradient buffer."""
        bufs = {}
        adj = u.x * 1e-3 + 1e-4  # a per-sample adjoint the compiler cannot fold away
        for name, c in lookups.items():
            if name not in tens:
                continue
            C = chans[name]
            buf = dr.zeros(mi.Float, R * R * R * C)
            for j in range(c):
                off = offsets[j % len(offsets)]
                q = dr.clip((u + mi.Vector3f(*off)) * R - 0.5, 0.0, R - 1.0)
                i0 = mi.Vector3i(dr.minimum(dr.floor(q), R - 2.0))
                f = q - mi.Vector3f(i0)
                for corner in range(8):
                    bx, by, bz = corner & 1, (corner >> 1) & 1, corner >> 2
                    w = ((f.x if bx else 1.0 - f.x) * (f.y if by else 1.0 - f.y) * (f.z if bz else 1.0 - f.z))
                    idx = mi.UInt32(((i0.z + bz) * R + (i0.y + by)) * R + (i0.x + bx)) * C
                    for ch in range(C):
                        dr.scatter_reduce(dr.ReduceOp.Add, buf, adj * w, idx + ch)
            bufs[name] = buf
        return list(bufs.values())

    fw, bw = [], []
    with dr.suspend_grad():
        for r in range(reps + 1):
            t0 = time.perf_counter()
            s = lookups_sum()
            dr.eval(s)
            dr.sync_thread()
            t1 = time.perf_counter()
            g = scatter_grads()
            dr.eval(g)
            dr.sync_thread()
            t2 = time.perf_counter()
            if r > 0:  # the first round compiles
                fw.append(t1 - t0)
                bw.append(t2 - t1)
            del s, g
    return {"samples": int(len(pts)), "grid": R, "lookups_per_sample": dict(lookups),
            "shadow_lookups_per_sample": shadow_lookups,
            "forward_s": float(np.median(fw)), "backward_s": float(np.median(bw))}


# ------------------------------------------------------------ bytes model ---
def bytes_per_step(st, stats, lookups: dict, shadow_lookups: int, tv_every: int, refresh_every: int,
                   refresh_samples: float):
    """Estimated bytes touched by one step (gathers and scatters of 8 texels of 4 bytes per channel)."""
    chans = {"sigma": 1, "albedo": 3, "roughness": 1, "normal": 3}
    S = stats["samples_per_ray_evaluated"] * stats["rays"]
    fwd = S * (sum(8 * 4 * chans[g] * c for g, c in lookups.items()) + shadow_lookups * 8 * 4)
    opt_names = list(st.opt.keys())
    grad_bytes = S * sum(8 * 4 * chans.get(g, 0) * c for g, c in lookups.items() if g in opt_names)
    bwd = fwd + 2 * grad_bytes  # re-gather + atomic read-modify-write of the gradients
    grid = 0.0
    tv = 0.0
    for k in opt_names:
        n = float(dr_size(st.opt[k]))
        grid += n * 4 * (7 + 3 + 3)  # Adam (p, g, m, v in; p, m, v out), finite check, projection
        if k in ("sigma", "albedo"):
            tv += n * 4 * 10 / tv_every
    refresh = (refresh_samples * 8 * 4 / refresh_every) if refresh_every else 0.0
    return {"forward": fwd, "backward": bwd, "grid_updates": grid, "tv": tv, "refresh_amortised": refresh,
            "total": fwd + bwd + grid + tv + refresh}


def dr_size(t):
    import drjit as dr
    return dr.width(t) if not hasattr(t, "shape") else int(math.prod(t.shape))


# ------------------------------------------------------------------ main ---
def _sum_steps(steps, skip_first=True):
    """Mean per step of each phase's totals (the first step, which compiles, left out)."""
    use = steps[1:] if skip_first and len(steps) > 1 else steps
    out = {}
    for ph in PHASES:
        if ph == "setup":
            continue
        out[ph] = {k: sum(s[ph][k] for s in use) / len(use) for k in Profiler._zero()}
    return out


def _totals(steps):
    out = Profiler._zero()
    for s in steps:
        for ph, v in s.items():
            for k in out:
                out[k] += v[k]
    return out


def stage_probe(st, args, micro: bool):
    """Samples per ray, lookups per sample, bytes (and the microbenchmark) on one batch of stage ``st``."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    from npr_mi.jit import aligned

    idx, jit = st.rays.draw(st.seed, st.index, 0, int(st.cfg.batch_rays))
    o_np, d_np = st.rays.o[idx].astype(np.float64), st.rays.d[idx].astype(np.float64)
    o, d, _, _ = st.rays.batch(idx)
    jitter = mi.Float(aligned(jit))
    stats = sample_stats(st, o, d, jitter, args.lanes)
    field = st.model.field
    # lookups per sample: trace (no launch) the model's per-sample query once, as the march body does
    before = dict(field.lookups)
    with dr.suspend_grad():
        _ = st.model.sample(o + d, -d, mi.Bool(True))
    lookups = {k: field.lookups[k] - before.get(k, 0) for k in field.lookups if field.lookups[k] - before.get(k, 0)}
    del _
    if "sigma_central" in lookups:  # one shared stencil of 32 σ texels: as many as 4 trilinear lookups
        lookups["sigma"] = lookups.get("sigma", 0) + 4 * lookups.pop("sigma_central")
    shadow_lookups = len(st.model.shadow) if st.model.shadow else 0
    R = st.resolution
    Rs = min(st.cfg.light_grid_res, R)
    vox = float(np.min(field.voxel_size))
    # a shadow ray from a voxel centre crosses on average about half the box diagonal
    refresh_samples = Rs ** 3 * (0.5 * field.diagonal / vox) * max(1, shadow_lookups)
    refresh_every = st.cfg.shadow_refresh if st.fits_sigma else 0
    byt = bytes_per_step(st, stats, lookups, shadow_lookups, st.cfg.tv_every, refresh_every, refresh_samples)
    sigma = np.asarray(st.opt["sigma"] if "sigma" in st.opt.keys() else st.fixed["sigma"], np.float64)
    probe = {k: v for k, v in stats.items() if not k.startswith("_")}
    probe.update({"lookups_per_sample": lookups, "shadow_lookups_per_sample": shadow_lookups,
                  "bytes_per_step": byt, "grid_voxels": int(sigma.size),
                  "nonempty_voxel_fraction": float(np.mean(sigma * st.cfg.step_scale * vox >= 1e-4)),
                  "carve_fraction": float(np.mean(np.asarray(st.carve) > 0.5)) if st.carve is not None else None})
    if micro:
        pts = sample_positions(o_np, d_np, jit, stats, args.lanes)
        probe["micro"] = microbench(st, pts, lookups, shadow_lookups, args.micro_reps)
    return probe


def run_pass(args, attribute: bool):
    import drjit as dr

    import npr_mi.fit.loop as loop
    from npr_mi.fit import fit_data
    from npr_mi.fit.config import preset as make_preset

    cfg = make_preset(args.preset)
    full_cfg = cfg
    if not args.full:
        cfg = cfg.replace(iterations=tuple(min(i, args.steps) for i in cfg.iterations),
                          band_iterations=min(cfg.band_iterations, args.steps),
                          refine_iterations=min(cfg.refine_iterations, args.steps))
    data = fit_data(args.dataset, "train")
    prof = Profiler(dr, sync=attribute)
    record = {"stages": []}
    top = max(cfg.resolutions)

    def on_stage_end(st):
        if attribute:
            record["stages"][-1]["probe"] = stage_probe(st, args, micro=(st.resolution == top and not st.refine))

    restore = install_hooks(loop, prof, attribute, record, on_stage_end)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.set_flag(dr.JitFlag.LaunchBlocking, attribute)
    dr.kernel_history_clear()
    t0 = time.perf_counter()
    try:
        # the attributed pass traces every step (its hooks run in Python); the plain pass
        # replays frozen steps where a fit does
        loop.fit_field(data, cfg, seed=0, desc="profile " + ("attributed" if attribute else "plain"),
                       freeze=False if attribute else "auto")
    finally:
        restore()
        dr.set_flag(dr.JitFlag.LaunchBlocking, False)
    wall = time.perf_counter() - t0
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    dr.kernel_history_clear()
    return {"cfg": cfg, "full_cfg": full_cfg, "record": record, "wall": wall}


def _phase_sum(acc, key):
    return sum(v[key] for v in acc.values())


def main(argv=None):
    args = parse_args(argv)
    if args.cache == "cold":
        os.environ["DRJIT_CACHE_DIR"] = tempfile.mkdtemp(prefix="npr_mi_prof_cache_")
    import drjit as dr
    import numpy as np

    import npr_mi  # noqa: F401
    import mitsuba as mi

    from npr_mi.utils import atomic_path

    if args.threads > 0:
        dr.set_thread_count(args.threads)
    print(f"variant {mi.variant()}, {dr.thread_count()} Dr.Jit threads, cache {args.cache} "
          f"({os.environ.get('DRJIT_CACHE_DIR', 'default')}), dataset {args.dataset}", flush=True)

    plain = None if args.skip_plain else run_pass(args, attribute=False)
    attr = run_pass(args, attribute=True)
    cfg, full_cfg = attr["cfg"], attr["full_cfg"]
    # one count per stage, in the fit's order: grids, the band (band_factor > 0), the refinement
    full_iters = (list(full_cfg.iterations) + ([full_cfg.band_iterations] if full_cfg.band_factor > 0 else [])
                  + ([full_cfg.refine_iterations] if full_cfg.refine_iterations else []))

    stages_out = []
    for si, sa in enumerate(attr["record"]["stages"]):
        st = sa["stage_obj"]
        steps = sa["steps"]
        per = _sum_steps(steps)
        n_full = full_iters[si] if si < len(full_iters) else sa["iterations"]
        row = {"stage": sa["index"], "resolution": sa["resolution"], "refine": sa["refine"], "label": sa["label"],
               "steps_profiled": len(steps), "iterations_full": n_full}
        ph = {k: per[k] for k in PHASES if k != "setup"}
        exec_ = {k: v["exec"] for k, v in ph.items()}
        comp = {k: v["codegen"] + v["backend"] for k, v in ph.items()}
        py = {k: max(0.0, v["wall"] - v["exec"] - v["codegen"] - v["backend"]) for k, v in ph.items()}
        row["attributed_per_step_s"] = {
            "forward": exec_["forward"], "backward": exec_["backward"], "loss": exec_["loss"],
            "update": exec_["adam"] + exec_["projection"], "adam": exec_["adam"],
            "projection": exec_["projection"], "tv": exec_["tv"], "refresh": exec_["refresh"],
            "data": exec_["data"], "compile": sum(comp.values()), "python": sum(py.values()),
            "wall": sum(v["wall"] for v in ph.values())}
        row["python_by_phase_s"] = py
        row["launches_by_phase"] = {k: v["launches"] for k, v in ph.items()}
        row["launches_per_step_attributed"] = sum(v["launches"] for v in ph.values())
        tot = _totals(steps)
        row["attributed_stage"] = {"steps_wall_s": tot["wall"], "steps_compile_s": tot["codegen"] + tot["backend"],
                                   "launches": tot["launches"], "kernels_compiled": tot["compiled"],
                                   "kernels_from_disk_cache": tot["disk_hits"],
                                   "steps_codegen_s": tot["codegen"], "steps_backend_s": tot["backend"],
                                   "setup_wall_s": sa["setup"]["wall"] + sa["setup_refresh"]["wall"]}
        row["refresh_s_each"] = float(sa["setup_refresh"]["wall"])
        if plain is not None:
            sp = plain["record"]["stages"][si]
            psteps = sp["steps"]
            walls = [_phase_sum(s, "wall") for s in psteps]
            ptot = _totals(psteps)
            setup_comp = sum(sp[k]["codegen"] + sp[k]["backend"] for k in ("setup", "setup_refresh"))
            row["plain"] = {
                "step_wall_first_s": walls[0], "step_wall_median_s": float(np.median(walls[1:])),
                "step_wall_mean_s": float(np.mean(walls[1:])),
                "steps_wall_s": float(sum(walls)), "steps_compile_s": ptot["codegen"] + ptot["backend"],
                "compile_first_step_s": _phase_sum(psteps[0], "codegen") + _phase_sum(psteps[0], "backend"),
                "codegen_s": ptot["codegen"] + sum(sp[k]["codegen"] for k in ("setup", "setup_refresh")),
                "backend_s": ptot["backend"] + sum(sp[k]["backend"] for k in ("setup", "setup_refresh")),
                "kernels_compiled": ptot["compiled"] + sp["setup"]["compiled"] + sp["setup_refresh"]["compiled"],
                "kernels_from_disk_cache": ptot["disk_hits"] + sp["setup"]["disk_hits"] + sp["setup_refresh"]["disk_hits"],
                "launches_per_step": float(np.median([_phase_sum(s, "launches") for s in psteps[1:]])),
                "other_ops_per_step": float(np.median([_phase_sum(s, "other_ops") for s in psteps[1:]])),
                "setup_wall_s": sp["setup"]["wall"] + sp["setup_refresh"]["wall"], "setup_compile_s": setup_comp,
                "compile_s": ptot["codegen"] + ptot["backend"] + setup_comp}
        # shadow refreshes of the full schedule: one in the set-up, one every shadow_refresh steps of a σ stage
        row["refreshes_full"] = int(1 + ((n_full - 1) // cfg.shadow_refresh
                                         if (st.fits_sigma and cfg.shadow_refresh > 0) else 0))
        row["probe"] = sa.get("probe")
        stages_out.append(row)

    # projection to the full schedule: plain step wall (median of the warm steps) × iterations
    proj = []
    for row in stages_out:
        a, n = row["attributed_per_step_s"], row["iterations_full"]
        pl = row.get("plain")
        step = pl["step_wall_median_s"] if pl else a["wall"]
        first = pl["step_wall_first_s"] if pl else a["wall"]
        setup = pl["setup_wall_s"] if pl else row["attributed_stage"]["setup_wall_s"]
        comp = pl["compile_s"] if pl else row["attributed_stage"]["steps_compile_s"]
        extra_ref = (row["refreshes_full"] - 1) * row["refresh_s_each"]
        parts = {k: a[k] * n for k in ("forward", "backward", "loss", "update", "tv", "python")}
        parts["refresh"] = row["refreshes_full"] * row["refresh_s_each"]
        parts["compile"] = comp
        proj.append({"stage": row["stage"], "resolution": row["resolution"], "label": row["label"], "iterations": n,
                     "seconds": setup + first + (n - 1) * step + extra_ref, "parts_s": parts})

    micro, ratio = None, None
    r_top = next((r for r in stages_out if r["probe"] and "micro" in r["probe"]), None)
    if r_top is not None:
        micro = r_top["probe"]["micro"]
        a = r_top["attributed_per_step_s"]
        march = a["forward"] + a["backward"]
        step_wall = r_top["plain"]["step_wall_median_s"] if "plain" in r_top else a["wall"]
        # the adjoint march re-evaluates the lookups of the primal one, then scatters their gradients
        bare = 2 * micro["forward_s"] + micro["backward_s"]
        ratio = {"grid": micro["grid"], "march_s": march, "step_wall_s": step_wall, "bare_s": bare,
                 "forward_ratio": a["forward"] / micro["forward_s"],
                 "backward_ratio": a["backward"] / (micro["forward_s"] + micro["backward_s"]),
                 "march_ratio": march / bare, "step_ratio": step_wall / bare}

    out = {"benchmark": "fit_profile", "dataset": str(args.dataset), "preset": args.preset,
           "variant": mi.variant(), "threads": dr.thread_count(), "cache": args.cache,
           "steps_per_stage": None if args.full else args.steps, "full": bool(args.full),
           "batch_rays": cfg.batch_rays, "shadow_refresh": cfg.shadow_refresh, "tv_every": cfg.tv_every,
           "wall_plain_s": plain["wall"] if plain else None, "wall_attributed_s": attr["wall"],
           "stages": stages_out, "projection_full_schedule": proj,
           "projected_full_fit_s": float(sum(p["seconds"] for p in proj)),
           "microbenchmark": micro, "ratio": ratio,
           "note": ("attributed seconds come from the LaunchBlocking pass (kernel execution times of the "
                    "kernel history, per phase, warm steps); python = phase wall time outside kernels and "
                    "compilers; plain = the unmodified fit with the kernel history on; bytes are estimates")}
    outp = Path(args.out)
    outp.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(outp, suffix=".json") as tmp:
        Path(tmp).write_text(json.dumps(out, indent=1, default=float))
    from _report import print_and_save

    print_and_save(print_table, out, Path(args.out).with_suffix(".md"))
    print(f"wrote {outp}")


def print_table(out):
    print()
    print(f"### fit profile — {out['preset']}, {out['variant']}, {out['threads']} threads, "
          f"batch {out['batch_rays']}, {'full' if out['full'] else str(out['steps_per_stage']) + ' steps/stage'}, "
          f"cache {out['cache']}")
    print()
    print("Per warm step (ms, LaunchBlocking pass; kernel execution per phase, compile = codegen+backend, "
          "python = host time outside kernels):")
    print()
    print("| stage | grid | step wall plain | step wall attr. | forward | backward | loss | update (Adam+proj.) "
          "| TV+finite | refresh | python | launches/step | samples/ray eval / chord / packet | empty % | outside hull % | MB/step |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in out["stages"]:
        a, p = r["attributed_per_step_s"], r["probe"]
        pl = r.get("plain", {})
        ms = lambda x: f"{1e3 * x:.1f}"  # noqa: E731
        oh = p["outside_hull_fraction"]
        print(f"| {r['stage']} | {r.get('label', str(r['resolution']) + '³')} "
              f"| {ms(pl['step_wall_median_s']) if pl else '-'} | {ms(a['wall'])} | {ms(a['forward'])} "
              f"| {ms(a['backward'])} | {ms(a['loss'])} | {ms(a['update'])} | {ms(a['tv'])} | {ms(a['refresh'])} "
              f"| {ms(a['python'])} | {pl.get('launches_per_step', r['launches_per_step_attributed']):.0f} "
              f"| {p['samples_per_ray_evaluated']:.1f} / {p['samples_per_ray_max_chord']:.1f} / "
              f"{p['samples_per_ray_packet']:.1f} | {100 * p['empty_fraction']:.0f} "
              f"| {'-' if oh is None else f'{100 * oh:.0f}'} | {p['bytes_per_step']['total'] / 1e6:.0f} |")
    print()
    print("Per stage, projected to the full schedule (s): compile is the plain pass's codegen+backend (cold cache "
          "if --cache cold), refresh = refreshes × seconds each:")
    print()
    print("| stage | grid | iterations | total | compile | forward | backward | loss | update | TV+finite | refresh | python |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for p in out["projection_full_schedule"]:
        q = p["parts_s"]
        print(f"| {p['stage']} | {p.get('label', str(p['resolution']) + '³')} | {p['iterations']} | {p['seconds']:.1f} | {q['compile']:.1f} "
              f"| {q['forward']:.1f} | {q['backward']:.1f} | {q['loss']:.1f} | {q['update']:.1f} | {q['tv']:.1f} "
              f"| {q['refresh']:.1f} | {q['python']:.1f} |")
    T = out["projected_full_fit_s"]
    tot = {}
    for p in out["projection_full_schedule"]:
        for k, v in p["parts_s"].items():
            tot[k] = tot.get(k, 0.0) + v
    S = sum(tot.values()) or 1.0
    print(f"\nprojected full fit: {T:.1f} s (plain step walls); shares of the attributed parts ({S:.1f} s): "
          + ", ".join(f"{k} {100 * v / S:.1f}%" for k, v in sorted(tot.items(), key=lambda kv: -kv[1])))
    r = out.get("ratio")
    if r:
        m = out["microbenchmark"]
        print(f"\nmicrobenchmark at {r['grid']}³: {m['samples']} samples × lookups {m['lookups_per_sample']} "
              f"+ {m['shadow_lookups_per_sample']} shadow: bare forward {1e3 * m['forward_s']:.1f} ms, "
              f"bare scatter-add {1e3 * m['backward_s']:.1f} ms; march/bare = {r['march_ratio']:.2f}× "
              f"(forward {r['forward_ratio']:.2f}×, backward {r['backward_ratio']:.2f}×), "
              f"whole step/bare = {r['step_ratio']:.2f}×")


if __name__ == "__main__":
    main()
