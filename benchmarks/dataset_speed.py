"""Speed of `npr-mi dataset` with its defaults (48 + 16 views, 256², 128 spp) on the default scene.

Measures, in one process:

* the full ``make_dataset`` run (what ``npr-mi dataset scenes/spot.xml OUT`` does), target < 120 s;
* a per-view breakdown (path tracing, ground-truth AOVs, ground-truth lines, file writing);
* a baseline that loads the scene and builds a new sensor for every view (what a naive loop over
  ``mi.load_file`` + ``mi.render`` does), against the reused scene/sensor of ``ViewRenderer``;
* the noise of the renders: PSNR between two renders of the same view with different seeds
  (the error of one render against the noise-free image is about 3 dB better than this).

Writes ``benchmarks/results/dataset_speed.json``.  Run: ``python benchmarks/dataset_speed.py``.
"""
from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("NPR_MI_QUIET", "1")

import npr_mi  # noqa: E402
import mitsuba as mi  # noqa: E402

from npr_mi.data import DatasetConfig, make_dataset  # noqa: E402

from npr_mi.demo import DEMO_RADIUS  # noqa: E402
from npr_mi.data.dataset import LINE_TYPES, _write_mask_png, write_rgba_png  # noqa: E402
from npr_mi.data.exr import write_exr  # noqa: E402
from npr_mi.data.groundtruth import ViewRenderer, load_scene, material_table, render_gt  # noqa: E402

SCENE = ROOT / "scenes" / "spot.xml"
TARGET_S = 120.0


def _psnr(a, b, mask=None):
    d = (a - b) ** 2
    mse = d[mask].mean() if mask is not None else d.mean()
    return float(10 * np.log10(1.0 / max(mse, 1e-20)))


def main() -> None:
    cfg = DatasetConfig(radius=DEMO_RADIUS)
    res: dict = {"scene": str(SCENE.relative_to(ROOT)), "settings": cfg.__dict__.copy(),
                 "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                             "mitsuba": mi.__version__, "variant": mi.variant(),
                             "load_average_before": list(os.getloadavg())}}

    # ---- the full command ------------------------------------------------
    with tempfile.TemporaryDirectory() as tmp:
        c0, t0 = os.times(), time.perf_counter()
        make_dataset(SCENE, Path(tmp) / "spot", cfg)
        total, c1 = time.perf_counter() - t0, os.times()
    cpu = (c1.user - c0.user) + (c1.system - c0.system)
    n_views = cfg.views + cfg.test_views
    # other work on a shared machine slows the wall clock; the CPU time of this process does not
    # depend on it, and CPU time / cores is the wall time the run would take on an idle machine
    idle_est = cpu / (os.cpu_count() or 1)
    res["full"] = {"seconds": total, "cpu_seconds": cpu, "idle_machine_estimate_seconds": idle_est,
                   "views": n_views, "seconds_per_view": total / n_views,
                   "target_seconds": TARGET_S, "under_target": total < TARGET_S}
    print(f"make_dataset defaults: {total:.1f} s wall for {n_views} views ({total / n_views:.2f} s/view), "
          f"{cpu:.1f} s CPU (~{idle_est:.0f} s on an idle {os.cpu_count()}-core machine); "
          f"target {TARGET_S:.0f} s -> {'OK' if total < TARGET_S else 'TOO SLOW'}")

    # ---- breakdown per view (warm kernels) --------------------------------
    from npr_mi.data.gt_lines import mesh_lines

    scene = load_scene(SCENE)
    mats = material_table(scene)
    cams = cfg.cameras("train")[:4]
    r = ViewRenderer(scene, spp=cfg.spp, max_depth=cfg.max_depth)
    r.render(cams[0], seed=99)  # warm
    phase = {"path_trace": 0.0, "gt_aovs": 0.0, "gt_lines": 0.0, "write_files": 0.0}
    with tempfile.TemporaryDirectory() as tmp:
        for i, cam in enumerate(cams):
            t = time.perf_counter(); rgba = r.render(cam, seed=i); phase["path_trace"] += time.perf_counter() - t
            t = time.perf_counter(); gt = render_gt(scene, cam, mats); phase["gt_aovs"] += time.perf_counter() - t
            t = time.perf_counter(); lm = mesh_lines(scene, cam, cfg.crease_deg)
            phase["gt_lines"] += time.perf_counter() - t
            t = time.perf_counter()
            write_rgba_png(Path(tmp) / f"{i}.png", rgba)
            write_exr(Path(tmp) / f"{i}.exr", gt)
            for k in LINE_TYPES:
                _write_mask_png(Path(tmp) / f"{i}_{k}.png", lm[k])
            phase["write_files"] += time.perf_counter() - t
    res["per_view_seconds"] = {k: v / len(cams) for k, v in phase.items()}
    print("per view: " + ", ".join(f"{k} {v / len(cams):.3f} s" for k, v in phase.items()))

    # ---- baseline: reload the scene and make a new sensor for every view --
    integ = {"type": "path", "max_depth": cfg.max_depth, "hide_emitters": True}
    t0 = time.perf_counter()
    for i, cam in enumerate(cams):
        s = mi.load_file(str(SCENE))
        img = mi.render(s, sensor=mi.load_dict(cam.sensor_dict(spp=r.spp_used, sampler=r.sampler)),
                        integrator=mi.load_dict(integ), seed=i, spp=r.spp_used)
        np.asarray(img)
    base = (time.perf_counter() - t0) / len(cams)
    ours = phase["path_trace"] / len(cams)
    res["baseline_reload_per_view_seconds"] = base
    res["reused_scene_per_view_seconds"] = ours
    res["speedup_vs_reload"] = base / ours
    print(f"path tracing per view: reused scene/sensor {ours:.3f} s, reload per view {base:.3f} s "
          f"(x{base / ours:.2f})")

    # ---- noise: stratified (ours) against independent samples, same count ----
    res["noise"] = {}
    for name, rr in (("stratified", r), ("independent", ViewRenderer(scene, spp=r.spp_used, max_depth=cfg.max_depth,
                                                                      sampler="independent"))):
        a = rr.render(cams[1], seed=1000)
        b = rr.render(cams[1], seed=2000)
        fg = (a[..., 3] > 0.99) & (b[..., 3] > 0.99)
        p2 = _psnr(a[..., :3][fg], b[..., :3][fg])
        res["noise"][name] = {"spp": rr.spp_used, "psnr_between_two_seeds_fg_db": p2,
                              "est_psnr_vs_noise_free_fg_db": p2 + 10 * np.log10(2),
                              "rms_noise_fg": float(np.sqrt(((a[..., :3][fg] - b[..., :3][fg]) ** 2).mean() / 2))}
        print(f"noise, {name} sampler at {rr.spp_used} spp: foreground PSNR between two seeds {p2:.1f} dB "
              f"(~{p2 + 3.0:.1f} dB against the noise-free image)")

    res["machine"]["load_average_after"] = list(os.getloadavg())
    out = ROOT / "benchmarks" / "results" / "dataset_speed.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
