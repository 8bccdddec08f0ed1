"""Cost as the work grows: fit step and short-fit time against image size, view count and grid; render and scan against image size.

Three sweeps, each a log-log fit ``time ∝ size^slope``:

* **image resolution** (``--res-list``, default 128 256 512, ``--views`` views): datasets of
  ``scenes/spot.xml`` rendered at low spp into ``--data-dir`` (reused when they match), then a
  *short fit* — the preset's stages (the band's and the refinement's too) with ``--steps``
  steps each — timed as its parts: loading
  the images (``fit_data``), the training-ray table (``Rays``), the visual hull, the stage
  set-ups (upsampling, carve mask, shadow grids), the first step of each stage (kernel compile)
  and the warm steps.  The step time (median warm step of the final grid) should not depend on
  the image size (the batch is fixed); the data terms do.
* **view count** (``--views-list``, default 16 32 64 128, at ``--views-res``): the same.
* **final grid** (``--grids``, default 64 128 256): two steps of the preset's first stage, then
  one stage of ``--steps`` steps at that grid (no band stage after it), on the first dataset;
  the step time grows with the samples per ray (∝ R) and with the full-grid
  Adam/TV/projection passes (∝ R³).
* **render and scan** against resolution (``--render-res``, default 128 256 512):
  ``npr_mi.field.march.render_aovs`` (albedo, depth, normal, opacity) and
  ``npr_mi.edges.scan.scan`` (opacity mode) of one test view of a field (``--field``, else the
  short fit of the first resolution's dataset), median of ``--reps`` warm runs.

The terms of each point are stored, and the dominant one named.  Writes
``benchmarks/results/scaling.json`` and ``scaling.png``; prints a markdown summary.

Usage::

    python benchmarks/scaling.py [--steps 6] [--res-list 128 256 512] [--views 32]
        [--views-list 16 32 64 128] [--views-res 128] [--grids 64 128 256]
        [--render-res 128 256 512] [--field FIT.npz] [--data-dir /tmp/npr_mi_scaling] [--spp 16]
        [--skip res,views,grid,render] [--update]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SWEEPS = ("res", "views", "grid", "render")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default=str(ROOT / "scenes" / "spot.xml"))
    p.add_argument("--preset", default="default")
    p.add_argument("--steps", type=int, default=6, help="steps per stage of a short fit (default: %(default)s)")
    p.add_argument("--res-list", type=int, nargs="+", default=[128, 256, 512])
    p.add_argument("--views", type=int, default=32, help="views of the resolution sweep (default: %(default)s)")
    p.add_argument("--views-list", type=int, nargs="+", default=[16, 32, 64, 128])
    p.add_argument("--views-res", type=int, default=128, help="image size of the view sweep (default: %(default)s)")
    p.add_argument("--grids", type=int, nargs="+", default=[64, 128, 256])
    p.add_argument("--render-res", type=int, nargs="+", default=[128, 256, 512])
    p.add_argument("--reps", type=int, default=3, help="warm repetitions of render and scan")
    p.add_argument("--field", default=None, help="fit file (.npz) for the render/scan sweep")
    p.add_argument("--spp", type=int, default=16, help="path-tracing spp of the datasets (timing only)")
    p.add_argument("--data-dir", default="/tmp/npr_mi_scaling")
    p.add_argument("--skip", default="", help=f"comma-separated sweeps to skip ({', '.join(SWEEPS)})")
    p.add_argument("--update", action="store_true",
                   help="keep the sweeps of an existing --out JSON that this run skips")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "scaling.json"))
    args = p.parse_args(argv)
    skip = {s for s in args.skip.split(",") if s}
    bad = skip - set(SWEEPS)
    if bad:
        p.error(f"--skip: unknown sweep(s) {', '.join(sorted(bad))} (expected {', '.join(SWEEPS)})")
    args.skip = skip
    if args.steps < 2:
        p.error("--steps: must be >= 2 (the first step of a stage compiles)")
    for name in ("res_list", "views_list", "grids", "render_res"):
        if any(v < 2 for v in getattr(args, name)):
            p.error(f"--{name.replace('_', '-')}: values must be >= 2")
    if not Path(args.scene).exists():
        p.error(f"--scene: {args.scene} does not exist")
    if args.field is not None and not Path(args.field).exists():
        p.error(f"--field: {args.field} does not exist")
    return args


def slope(xs, ys):
    """Least-squares slope and prefactor of log y against log x."""
    xs, ys = np.asarray(xs, np.float64), np.asarray(ys, np.float64)
    ok = (xs > 0) & (ys > 0)
    if ok.sum() < 2:
        return None, None
    b, a = np.polyfit(np.log(xs[ok]), np.log(ys[ok]), 1)
    return float(b), float(np.exp(a))


def dataset(args, views: int, res: int) -> Path:
    from npr_mi.data import DatasetConfig, dataset_matches, make_dataset
    from npr_mi.demo import DEMO_RADIUS

    cfg = DatasetConfig(views=views, test_views=2, res=res, spp=args.spp, radius=DEMO_RADIUS)
    out = Path(args.data_dir) / f"{Path(args.scene).stem}_{views}v_{res}px_{args.spp}spp"
    if not dataset_matches(out, args.scene, cfg):
        print(f"  rendering {out} ...", flush=True)
        t0 = time.perf_counter()
        make_dataset(args.scene, out, cfg, overwrite=True, lines=False)
        print(f"  rendered in {time.perf_counter() - t0:.1f} s", flush=True)
    return out


class Timers:
    """Wall seconds of the parts of a fit, by wrapping the module globals fit_field calls."""

    def __init__(self):
        import npr_mi.fit.loop as loop

        self.loop = loop
        self.t = {"rays": 0.0, "hull": 0.0, "setup": 0.0}
        self.steps = []  # (stage index, resolution, seconds)
        self._orig = {k: getattr(loop, k) for k in ("Rays", "visual_hull", "begin_stage", "step")}

    def __enter__(self):
        import drjit as dr

        loop, orig, t = self.loop, self._orig, self.t
        cur = {"st": None}

        def timed(key, fn):
            def w(*a, **kw):
                t0 = time.perf_counter()
                r = fn(*a, **kw)
                t[key] += time.perf_counter() - t0
                return r
            return w

        def begin_stage(*a, **kw):
            t0 = time.perf_counter()
            st, params = orig["begin_stage"](*a, **kw)
            t["setup"] += time.perf_counter() - t0
            cur["st"] = st
            return st, params

        def step(st, it):
            t0 = time.perf_counter()
            r = orig["step"](st, it)
            dr.sync_thread()  # the step returns before its kernels have run: wait for them
            self.steps.append((st.index, st.resolution, st.refine, time.perf_counter() - t0))
            return r

        loop.Rays = timed("rays", orig["Rays"])
        loop.visual_hull = timed("hull", orig["visual_hull"])
        loop.begin_stage, loop.step = begin_stage, step
        return self

    def __exit__(self, *exc):
        for k, v in self._orig.items():
            setattr(self.loop, k, v)
        return False

    def summary(self):
        """Per stage: first step (compiles) and the median of the warm steps."""
        out = {}
        for idx, R, refine, s in self.steps:
            out.setdefault(idx, {"resolution": R, "refine": refine, "steps": []})["steps"].append(s)
        stages = []
        for idx in sorted(out):
            ss = out[idx]["steps"]
            stages.append({"stage": idx, "resolution": out[idx]["resolution"], "refine": out[idx]["refine"],
                           "first_step_s": ss[0], "step_s": float(np.median(ss[1:])) if len(ss) > 1 else ss[0],
                           "steps": len(ss)})
        return stages


def short_fit(ds: Path, cfg, label: str):
    """Time a short fit of dataset ``ds`` split into its parts."""
    from npr_mi.fit import fit_data

    t0 = time.perf_counter()
    data = fit_data(ds, "train")
    t_load = time.perf_counter() - t0
    with Timers() as tm:
        t1 = time.perf_counter()
        res = tm.loop.fit_field(data, cfg, seed=0, desc=label)
        t_fit = time.perf_counter() - t1
    stages = tm.summary()
    first = sum(s["first_step_s"] for s in stages)
    warm = sum(s["step_s"] * (s["steps"] - 1) for s in stages)
    terms = {"load": t_load, "rays": tm.t["rays"], "hull": tm.t["hull"], "stage_setup": tm.t["setup"],
             "first_steps": first, "warm_steps": warm}
    terms["other"] = max(0.0, t_load + t_fit - sum(terms.values()))
    final = [s for s in stages if not s["refine"]][-1]
    pixels = int(np.prod(data.images.shape[:3]))
    return {"views": int(data.images.shape[0]), "res": int(data.images.shape[1]), "pixels": pixels,
            "short_fit_s": t_load + t_fit, "step_s": final["step_s"], "stages": stages, "terms": terms,
            "dominant": max(terms, key=terms.get)}, res


def grid_point(ds: Path, cfg, R: int, steps: int):
    """A stage at grid R after two steps of the preset's first stage (so the visual hull and the
    initial σ are the default fit's): step time and the stage set-up of the R stage."""
    from npr_mi.fit import fit_data

    data = fit_data(ds, "train")
    r0 = cfg.resolutions[0]
    c = cfg.replace(resolutions=(r0, R), iterations=(2, steps), refine_iterations=0, band_factor=0)
    with Timers() as tm:
        t0 = time.perf_counter()
        tm.loop.fit_field(data, c, seed=0, desc=f"grid {R}³")
        wall = time.perf_counter() - t0
    st = tm.summary()[-1]
    terms = {"hull": tm.t["hull"], "rays": tm.t["rays"], "stage_setup": tm.t["setup"],
             "first_step": st["first_step_s"], "warm_steps": st["step_s"] * (st["steps"] - 1)}
    return {"grid": R, "step_s": st["step_s"], "first_step_s": st["first_step_s"], "stage_wall_s": wall,
            "terms": terms, "dominant": max(terms, key=terms.get)}


def render_point(field, cam, res: int, reps: int):
    import drjit as dr

    from npr_mi.edges.scan import scan
    from npr_mi.field.march import render_aovs

    c = cam.with_resolution(res)
    out = {}
    for name, fn in (("render_aovs", lambda: render_aovs(field, c, aovs=("albedo", "depth", "normal", "opacity"))),
                     ("scan", lambda: scan(field, c, mode="opacity"))):
        ts = []
        for r in range(reps + 1):
            t0 = time.perf_counter()
            v = fn()
            if name == "scan":
                np.asarray(v.silhouette)
            dr.sync_thread()
            ts.append(time.perf_counter() - t0)
        out[name + "_first_s"] = ts[0]
        out[name + "_s"] = float(np.median(ts[1:]))
    return {"res": res, "pixels": res * res, **out,
            "dominant": "render_aovs" if out["render_aovs_s"] >= out["scan_s"] else "scan"}


def plot(result, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker  # noqa: F401

    from npr_mi.utils import atomic_path

    fig, axes = plt.subplots(1, 4, figsize=(19, 4.2))
    panels = [("res", "pixels per view", "image size (pixels per view)"),
              ("views", "views", "number of training views"),
              ("grid", "grid", "final grid R (R³ voxels)"),
              ("render", "pixels", "image size (pixels)")]
    for ax, (key, xkey, xlabel) in zip(axes, panels):
        sw = result.get(key)
        if not sw:
            ax.set_visible(False)
            continue
        pts = sw["points"]
        if key == "res":
            x = [p["res"] ** 2 for p in pts]
        elif key == "views":
            x = [p["views"] for p in pts]
        elif key == "grid":
            x = [p["grid"] for p in pts]
        else:
            x = [p["pixels"] for p in pts]
        for series, label in sw["series"].items():
            y = [p[series] if series in p else p["terms"][series] for p in pts]
            b = sw["slopes"].get(series)
            ax.loglog(x, y, "-o", label=f"{label} (slope {b:.2f})" if b is not None else label)
        ax.set_xticks(x)
        ax.set_xticklabels([str(v) for v in x], fontsize=7)
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(xlabel)
        ax.set_ylabel("seconds")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle(f"npr-mi scaling ({result['variant']}, {result['threads']} threads, "
                 f"{result['steps']} steps per stage, batch {result['batch_rays']})")
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def _save(result, out: Path):
    """Write the JSON so far (after every sweep: a later failure keeps the finished sweeps)."""
    from npr_mi.utils import atomic_path

    with atomic_path(out, suffix=".json") as tmp:
        Path(tmp).write_text(json.dumps(result, indent=1, default=float))


def main(argv=None):
    args = parse_args(argv)
    import drjit as dr
    import mitsuba as mi

    import npr_mi  # noqa: F401
    from npr_mi.data import load_dataset
    from npr_mi.field.io import load_field
    from npr_mi.fit.config import preset as make_preset

    cfg = make_preset(args.preset)
    short = cfg.replace(iterations=tuple(min(i, args.steps) for i in cfg.iterations),
                        band_iterations=min(cfg.band_iterations, args.steps),
                        refine_iterations=min(cfg.refine_iterations, args.steps))
    result = {"benchmark": "scaling", "variant": mi.variant(), "threads": dr.thread_count(),
              "preset": args.preset, "steps": args.steps, "batch_rays": cfg.batch_rays, "spp": args.spp}
    if args.update and Path(args.out).exists():
        old = json.loads(Path(args.out).read_text())
        if old.get("variant") == result["variant"]:
            result.update({k: old[k] for k in SWEEPS if k in old and k in args.skip})
    field = load_field(args.field) if args.field else None
    first_ds = None

    if "res" not in args.skip:
        pts = []
        for r in args.res_list:
            ds = dataset(args, args.views, r)
            first_ds = first_ds or ds
            p, res = short_fit(ds, short, f"{r}²")
            if field is None:
                field = res.field
            pts.append(p)
            print(f"res {r}²: short fit {p['short_fit_s']:.1f} s, step {1e3 * p['step_s']:.0f} ms, "
                  f"dominant {p['dominant']}", flush=True)
        result["res"] = _sweep(pts, lambda p: p["res"] ** 2, "pixels per view")
        _save(result, Path(args.out))
    if "views" not in args.skip:
        pts = []
        for v in args.views_list:
            ds = dataset(args, v, args.views_res)
            first_ds = first_ds or ds
            done = [q for q in result.get("res", {}).get("points", []) if (q["views"], q["res"]) == (v, args.views_res)]
            if done:  # the same dataset was fitted in the resolution sweep
                p = done[0]
            else:
                p, res = short_fit(ds, short, f"{v} views")
                if field is None:
                    field = res.field
            pts.append(p)
            print(f"views {v}: short fit {p['short_fit_s']:.1f} s, step {1e3 * p['step_s']:.0f} ms, "
                  f"dominant {p['dominant']}", flush=True)
        result["views"] = _sweep(pts, lambda p: p["views"], "views")
        _save(result, Path(args.out))
    if "render" not in args.skip:
        ds = first_ds or dataset(args, args.views_list[0], args.views_res)
        if field is None:
            _, res = short_fit(ds, short, "field for render")
            field = res.field
        cam = load_dataset(ds, "test").cameras[0]
        pts = []
        for r in args.render_res:
            p = render_point(field, cam, r, args.reps)
            pts.append(p)
            print(f"render {r}²: render_aovs {1e3 * p['render_aovs_s']:.0f} ms, scan {1e3 * p['scan_s']:.0f} ms",
                  flush=True)
        px = [p["pixels"] for p in pts]
        result["render"] = {"points": pts, "series": {"render_aovs_s": "render_aovs", "scan_s": "scan"},
                            "slopes": {k: slope(px, [p[k] for p in pts])[0] for k in ("render_aovs_s", "scan_s")},
                            "x": "pixels", "field": args.field or "short fit"}
        _save(result, Path(args.out))
    if "grid" not in args.skip:
        ds = first_ds or dataset(args, args.views_list[0], args.views_res)
        first_ds = ds
        pts = []
        for R in args.grids:
            p = grid_point(ds, cfg, R, args.steps)
            pts.append(p)
            print(f"grid {R}³: step {1e3 * p['step_s']:.0f} ms, dominant {p['dominant']}", flush=True)
        sw = {"points": pts, "series": {"step_s": "step", "stage_setup": "stage set-up"},
              "slopes": {"step_s": slope([p["grid"] for p in pts], [p["step_s"] for p in pts])[0],
                         "stage_setup": slope([p["grid"] for p in pts], [p["terms"]["stage_setup"] for p in pts])[0]},
              "x": "grid resolution R", "dataset": str(ds)}
        result["grid"] = sw
        _save(result, Path(args.out))
    out = Path(args.out)
    _save(result, out)
    plot(result, out.with_suffix(".png"))
    from _report import print_and_save

    print_and_save(print_summary, result, Path(args.out).with_suffix(".md"))
    print(f"wrote {out} and {out.with_suffix('.png')}")


def _sweep(pts, xf, xname):
    x = [xf(p) for p in pts]
    series = {"short_fit_s": "short fit", "step_s": "step", "load": "load images", "rays": "ray table",
              "hull": "visual hull", "stage_setup": "stage set-up", "warm_steps": "warm steps"}
    slopes = {}
    for k in series:
        y = [p[k] if k in p else p["terms"][k] for p in pts]
        slopes[k] = slope(x, y)[0]
    return {"points": pts, "series": series, "slopes": slopes, "x": xname}


def print_summary(r):
    print()
    for key, title, xk in (("res", "image resolution", "res"), ("views", "views", "views")):
        sw = r.get(key)
        if not sw:
            continue
        print(f"### short fit against {title} ({r['steps']} steps/stage)\n")
        print(f"| {xk} | short fit s | step ms | load | rays | hull | stage set-up | first steps | warm steps | dominant |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for p in sw["points"]:
            t = p["terms"]
            print(f"| {p[xk]} | {p['short_fit_s']:.1f} | {1e3 * p['step_s']:.0f} | {t['load']:.2f} | {t['rays']:.2f} "
                  f"| {t['hull']:.2f} | {t['stage_setup']:.2f} | {t['first_steps']:.2f} | {t['warm_steps']:.2f} "
                  f"| {p['dominant']} |")
        print("\nlog-log slopes: " + ", ".join(f"{k} {v:.2f}" for k, v in sw["slopes"].items() if v is not None) + "\n")
    if r.get("grid"):
        print("### one stage against the grid\n")
        print("| grid | step ms | first step s | stage set-up s | dominant |")
        print("|---|---|---|---|---|")
        for p in r["grid"]["points"]:
            print(f"| {p['grid']}³ | {1e3 * p['step_s']:.0f} | {p['first_step_s']:.2f} | {p['terms']['stage_setup']:.2f} "
                  f"| {p['dominant']} |")
        print("\nlog-log slopes (against R): " + ", ".join(f"{k} {v:.2f}" for k, v in r["grid"]["slopes"].items()
                                                        if v is not None) + "\n")
    if r.get("render"):
        print("### render and scan against resolution (warm)\n")
        print("| res | render_aovs ms | scan ms | dominant |")
        print("|---|---|---|---|")
        for p in r["render"]["points"]:
            print(f"| {p['res']}² | {1e3 * p['render_aovs_s']:.0f} | {1e3 * p['scan_s']:.0f} | {p['dominant']} |")
        print("\nlog-log slopes (against pixels): " + ", ".join(
            f"{k} {v:.2f}" for k, v in r["render"]["slopes"].items() if v is not None) + "\n")


if __name__ == "__main__":
    main()
