"""Fit time against error after each coarse-to-fine stage, and the cost of each part of a step.

For each scene (default: spot and fandisk) this renders (or reuses) a dataset
and fits it with the inverse-rendering model.  After every coarse-to-fine stage
it records the cumulative fit wall seconds
(evaluation excluded), the test PSNR, normal MAE, albedo PSNR, mask IoU and depth
error.  A micro-benchmark then times one optimiser step (primal + adjoint march)
with and without the work a scene may not need — the specular lobe and roughness
grid, the shadow grid lookups, the albedo gradients — as ratios against the full model, and
what the 128³ shadow grid and a step of the refinement stage (σ frozen, shading with the normal
grid) cost beside it.  ``--step-timing-only`` runs just that micro-benchmark.

Writes ``benchmarks/results/fit_time_vs_error.json`` and ``.png``.

Usage::

    python benchmarks/fit_time_vs_error.py [--scenes spot fandisk] [--res 256] [--views 48]
        [--test-views 16] [--spp 128] [--preset default] [--eval-views 8] [--data-dir DIR]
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

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

import npr_mi  # noqa: E402,F401
from npr_mi.data import DatasetConfig, dataset_matches, load_dataset, make_dataset  # noqa: E402
from npr_mi.demo import DEMO_RADIUS  # noqa: E402
from npr_mi.eval import evaluate  # noqa: E402
from npr_mi.fit import fit_data, fit_field  # noqa: E402
from npr_mi.fit.config import preset as make_preset  # noqa: E402
from npr_mi.fit.data import Rays  # noqa: E402
from npr_mi.fit.loop import _model_for  # noqa: E402
from npr_mi.fit.params import initial_params, normal_grid, stage_field, stage_shape, upload, upsample  # noqa: E402
from npr_mi.jit import aligned  # noqa: E402
from npr_mi.utils import atomic_path  # noqa: E402

KEYS = ("psnr", "psnr_fg", "albedo_psnr", "normal_mae_deg", "depth_rel_err", "mask_iou")


def _dataset(scene: str, args) -> Path:
    cfg = DatasetConfig(views=args.views, test_views=args.test_views, res=args.res, spp=args.spp,
                        radius=DEMO_RADIUS)
    xml = ROOT / "scenes" / f"{scene}.xml"
    out = Path(args.data_dir) / f"{scene}_{args.views}v_{args.res}px_{args.spp}spp"
    if not dataset_matches(out, xml, cfg):
        print(f"rendering {out} ...", flush=True)
        make_dataset(xml, out, cfg, overwrite=True)
    return out


def _curve(data, test, cfg, n_eval):
    rows = []
    clock = [0.0]

    def cb(stage, field, model, entry):
        clock[0] += entry["seconds"]
        rep = evaluate(field, test, max_views=n_eval)
        row = {"stage": stage, "resolution": entry["resolution"], "iterations": entry["iterations"],
               "stage_seconds": entry["seconds"], "seconds": clock[0], "train_psnr": entry["psnr"],
               **{k: rep[k] for k in KEYS}, "render_ms_per_frame": rep["render_ms_per_frame"]}
        rows.append(row)
        print(f"  stage {stage} {entry['resolution']:4d}^3  {clock[0]:7.1f} s  "
              + "  ".join(f"{k}={row[k]:.4g}" if row[k] is not None else f"{k}=-" for k in KEYS),
              flush=True)

    res = fit_field(data, cfg, seed=0, callback=cb)
    return rows, res


def _step_timing(data, cfg, reps: int = 10) -> dict:
    """Seconds per optimiser step (primal + adjoint) of model variants, same rays and grids."""
    variants = {
        "full (specular, shadows)": dict(specular=True, shadows=True, frozen=()),
        "no specular lobe / roughness": dict(specular=False, shadows=True, frozen=()),
        "no shadow grid (ambient only)": dict(specular=True, shadows=False, frozen=()),
        "albedo frozen": dict(specular=True, shadows=True, frozen=("albedo",)),
        "shadow grid 64³ instead of 128³": dict(specular=True, shadows=True, frozen=(), light_grid_res=64),
        "refinement (σ frozen, normal grid)": dict(specular=True, shadows=True, frozen=("sigma", "normal"),
                                                  refine=True),
    }
    R = cfg.resolutions[-1]
    rays = Rays(data, cfg.background)
    setups = {}
    for name, v in variants.items():
        c = cfg
        lights = data.lights if v.get("shadows", True) else \
            [L for L in data.lights if L.get("type") == "constant"] or [{"type": "constant", "radiance": [0.5] * 3}]
        d = type(data)(data.cameras, data.images, lights, data.bbox_min, data.bbox_max, False)
        if "light_grid_res" in v:
            c = c.replace(light_grid_res=v["light_grid_res"])
        spec = v.get("specular", False)
        params = upsample(initial_params(d, c, spec, unknown_lights=not d.lights), stage_shape(d, R))
        if v.get("refine"):
            params["normal"] = normal_grid(params["sigma"][..., 0], c, c.normal_grid_blur, c.normal_sigma_sat)
        model = _model_for(d, c, stage_field(d, params), spec)
        model.use_normal_grid = bool(v.get("refine"))
        tens = {}
        for k, a in params.items():
            t = upload(a)
            if k not in v.get("frozen", ()):
                dr.enable_grad(t)
            tens[k] = t
        model.set_params(tens)
        model.refresh_shadows(c.light_grid_res)
        integ = mi.load_dict({"type": "field_fit", "step_scale": float(c.step_scale),
                              "normal_weight": float(c.weights.normal)})
        integ.model = model
        setups[name] = (integ, tens, c.batch_rays)
    times = {name: [] for name in variants}
    for it in range(reps):  # round robin: load changes on a shared machine hit every variant alike
        for name, (integ, tens, B) in setups.items():
            rng = np.random.default_rng([0, it])
            idx = rng.integers(0, len(rays), B)
            o, dd, _, _ = rays.batch(idx)
            jit = mi.Float(aligned(rng.random(B, dtype=np.float32)))
            t0 = time.perf_counter()
            with dr.suspend_grad():
                L, A = integ.march(dr.ADMode.Primal, o, dd, jit)
                dr.eval(L, A)
            integ.march(dr.ADMode.Backward, o, dd, jit, δL=mi.Color3f(1e-4), δA=mi.Float(1e-4),
                        L_total=L, A_total=A)
            dr.eval([dr.grad(t) for t in tens.values() if dr.grad_enabled(t)])
            times[name].append(time.perf_counter() - t0)
            for t in tens.values():
                if dr.grad_enabled(t):
                    dr.clear_grad(t)
    out = {name: float(np.median(ts[2:])) for name, ts in times.items()}  # first steps compile
    base = out["full (specular, shadows)"]
    return {"grid": R, "batch_rays": cfg.batch_rays,
            "seconds_per_step": out, "ratio_vs_full": {k: v / base for k, v in out.items()}}


def _plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(17, 4))
    panels = [("psnr", "test PSNR (dB)"), ("normal_mae_deg", "normal MAE (deg)"),
              ("albedo_psnr", "albedo PSNR (dB)"), ("depth_rel_err", "depth rel. error")]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for si, (scene, r) in enumerate(results.items()):
        for ki, (kind, style) in enumerate((("inverse_rendering", "-o"),)):
            colour = colours[si % len(colours)]
            rows = r[kind]
            t = [x["seconds"] for x in rows]
            for ax, (k, label) in zip(axes, panels):
                y = [x[k] for x in rows]
                if all(v is None for v in y):
                    continue
                ax.plot(t, y, style, color=colour, label=f"{scene} {kind.replace('_', ' ')}")
                ax.set_xlabel("fit wall time (s)")
                ax.set_ylabel(label)
    axes[0].legend(fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle("npr-mi fit: error against time, after each coarse-to-fine stage")
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", nargs="+", default=["spot", "fandisk"])
    p.add_argument("--res", type=int, default=256)
    p.add_argument("--views", type=int, default=48)
    p.add_argument("--test-views", type=int, default=16)
    p.add_argument("--spp", type=int, default=128)
    p.add_argument("--preset", default="default")
    p.add_argument("--eval-views", type=int, default=8, help="test views measured after each stage")
    p.add_argument("--data-dir", default="/tmp/npr_mi_bench")
    p.add_argument("--iter-scale", type=float, default=1.0, help="scale the preset's iterations (smoke runs)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "fit_time_vs_error"))
    p.add_argument("--step-timing-only", action="store_true",
                   help="only the per-step timings (written to OUT_steps.json)")
    args = p.parse_args(argv)
    cfg = make_preset(args.preset)
    if args.iter_scale != 1.0:
        cfg = cfg.replace(iterations=tuple(max(1, int(round(i * args.iter_scale))) for i in cfg.iterations))
    results = {}
    for scene in args.scenes:
        ds = _dataset(scene, args)
        data = fit_data(ds)
        test = load_dataset(ds, "test")
        print(f"{scene}: {len(data.cameras)} views {data.images.shape[2]}^2, diffuse_only={data.diffuse_only}",
              flush=True)
        r = {"dataset": str(ds)}
        if args.step_timing_only:
            r["step_timing"] = _step_timing(data, cfg)
            for k, v in r["step_timing"]["ratio_vs_full"].items():
                print(f"  step time {k:36s} x{v:.2f}", flush=True)
            results[scene] = r
            continue
        r["inverse_rendering"], _ = _curve(data, test, cfg, args.eval_views)
        r["step_timing"] = _step_timing(data, cfg)
        for k, v in r["step_timing"]["ratio_vs_full"].items():
            print(f"  step time {k:32s} x{v:.2f}", flush=True)
        results[scene] = r
    out = Path(args.out + "_steps" if args.step_timing_only else args.out)
    report = {"settings": {"preset": cfg.to_dict(), "views": args.views, "res": args.res, "spp": args.spp,
                           "eval_views": args.eval_views, "variant": mi.variant()},
              "results": results}
    with atomic_path(out.with_suffix(".json"), suffix=".json") as tmp:
        Path(tmp).write_text(json.dumps(report, indent=2))
    if not args.step_timing_only:
        _plot(results, out.with_suffix(".png"))
    print(f"wrote {out.with_suffix('.json')} and {out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
