"""A live NPR frame: Gooch + scan silhouettes + volume creases, per part, against the path it replaced.

For each resolution the warm frame of :class:`npr_mi.frame.FrameRenderer` (``style="gooch"``,
``LinesConfig(edges="scan-opacity", creases="volume")``) and the same frame composed as
``npr_mi.stylize.render_views`` did before (:mod:`_frame_baseline`, the modules at a pinned
commit loaded from git) run alternately in one process, ``--reps`` times each after a warm-up,
each time from another test camera (a viewer's frames each have a new camera);
the medians of wall and CPU (process) time per part give the ratios.  Parts: the AOV march,
shading, the scan, the crease kernels (with their read-back), the crease line extraction (numpy),
strokes, compositing, and the rest (Python glue, host↔device copies).

Also measured: the kernels compiled by a parameter change (Gooch parameters, crease angle, line
widths) and by a camera change (expected: none), the pixel differences of the two paths, and
silhouette / crease P/R/F at 1.5 px against the dataset's ground-truth lines for both paths.
The *live* rows are a viewer's coarser frame: scan slices and AOV march segments one voxel long
(``ScanConfig.step``, ``FrameRenderer(step=...)``; default half a voxel), timed and scored the same way.

Usage::

    python benchmarks/frame.py --fit FIT.npz --dataset DATASET [--res 128,256,512] [--reps 5] [--views 8]

Writes ``benchmarks/results/frame.json`` and ``frame.md``.  On a loaded machine compare only
the ratios (both paths run interleaved, under the same load).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import npr_mi  # noqa: E402,F401  (selects the variant)
import drjit as dr  # noqa: E402

from _frame_baseline import BASELINE_COMMIT, baseline_frame, load_baseline  # noqa: E402
from npr_mi.jit import jit_kernels  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
PARTS = ("aov_march", "shading", "scan", "crease_kernels", "crease_lines", "strokes", "compose")
TOL = 1.5


class Timer:
    """Wall and CPU seconds per part, accumulated by wrapping module functions."""

    def __init__(self):
        self.acc = {}

    def wrap(self, obj, name, part):
        f = getattr(obj, name)

        def g(*a, **k):
            w, c = time.perf_counter(), time.process_time()
            try:
                return f(*a, **k)
            finally:
                ws, cs = self.acc.get(part, (0.0, 0.0))
                self.acc[part] = (ws + time.perf_counter() - w, cs + time.process_time() - c)

        setattr(obj, name, g)

    def run(self, fn):
        self.acc = {}
        w, c = time.perf_counter(), time.process_time()
        fn()
        self.acc["total"] = (time.perf_counter() - w, time.process_time() - c)
        parts = {k: v for k, v in self.acc.items() if k != "total"}
        self.acc["other"] = tuple(self.acc["total"][i] - sum(v[i] for v in parts.values()) for i in (0, 1))
        return dict(self.acc)


def instrument():
    """Timers on the parts of the current and the baseline frame."""
    from npr_mi.frame import FrameRenderer

    cur, base = Timer(), Timer()
    lines = sys.modules["npr_mi.edges.lines"]
    creases = sys.modules["npr_mi.edges.creases"]
    shade = sys.modules["npr_mi.shading.field"]
    cur.wrap(FrameRenderer, "aovs", "aov_march")
    cur.wrap(shade, "shade_aovs", "shading")
    cur.wrap(lines, "scan", "scan")
    cur.wrap(creases, "_response_at", "crease_kernels")
    cur.wrap(creases, "crease_lines", "crease_lines")
    cur.wrap(lines, "strokes", "strokes")
    cur.wrap(lines, "compose_gooch", "compose")
    b = load_baseline()
    bl, bc = sys.modules["npr_frame_base.edges.lines"], sys.modules["npr_frame_base.edges.creases"]
    base.wrap(b.march, "render_aovs", "aov_march")
    base.wrap(b.shade, "shade_aovs", "shading")
    base.wrap(bl, "scan", "scan")
    base.wrap(bc, "crease_response", "crease_kernels")
    base.wrap(bc, "crease_lines", "crease_lines")
    base.wrap(bl, "strokes", "strokes")
    base.wrap(bl, "compose_gooch", "compose")
    return cur, base


def compiles(fn) -> int:
    """Kernels ``fn`` had to compile (not found in the in-memory kernel cache)."""
    return int(sum(1 for k in jit_kernels(fn) if not k.get("cache_hit", 0)))


def timings(field, cams, res_list, reps, lines, live=None):
    from npr_mi.frame import FrameRenderer
    from npr_mi.shading.formulas import style_of

    cur, base = instrument()
    fr = FrameRenderer(field)
    rough = field.roughness is not None
    out = {}
    for res in res_list:
        views = [cams[j % len(cams)].with_resolution(res) for j in range(reps + 1)]
        new = lambda cam: fr.render(cam, "gooch", lines=lines)  # noqa: E731
        old = lambda cam: baseline_frame(field, cam, "gooch", style_of("gooch"), None, lines,  # noqa: E731
                                         has_roughness=rough)
        new(views[-1]), old(views[-1])  # warm-up: compile, record
        rows = {"new": [], "old": []}
        for cam in views[:reps]:  # a new camera every frame, as in a viewer
            rows["new"].append(cur.run(lambda: new(cam)))
            rows["old"].append(base.run(lambda: old(cam)))
        rec = {}
        for key, rs in rows.items():
            names = PARTS + ("other", "total")
            rec[key] = {p: {"wall_ms": float(np.median([r.get(p, (0, 0))[0] for r in rs]) * 1e3),
                            "cpu_ms": float(np.median([r.get(p, (0, 0))[1] for r in rs]) * 1e3)} for p in names}
        rec["ratio_wall"] = rec["old"]["total"]["wall_ms"] / rec["new"]["total"]["wall_ms"]
        rec["ratio_cpu"] = rec["old"]["total"]["cpu_ms"] / rec["new"]["total"]["cpu_ms"]
        if live is not None:  # the coarser live variant, timed the same way
            live_lines, live_step = live
            fr_live = FrameRenderer(field, step=live_step)
            fr_live.render(views[-1], "gooch", lines=live_lines)  # warm-up
            rows_live = [cur.run(lambda: fr_live.render(cam, "gooch", lines=live_lines)) for cam in views[:reps]]
            rec["live"] = {p: {"wall_ms": float(np.median([r.get(p, (0, 0))[0] for r in rows_live]) * 1e3),
                               "cpu_ms": float(np.median([r.get(p, (0, 0))[1] for r in rows_live]) * 1e3)}
                           for p in PARTS + ("other", "total")}
        a, b = new(views[0]), old(views[0])
        d = np.abs(a - b).max(-1)
        rec["pixels_differing"] = int((d > 0.5 / 255).sum())
        rec["max_abs_diff"] = float(d.max())
        out[str(res)] = rec
        print(f"{res}²: frame {rec['new']['total']['wall_ms']:.0f} ms (cpu {rec['new']['total']['cpu_ms']:.0f}), "
              f"before {rec['old']['total']['wall_ms']:.0f} ms (cpu {rec['old']['total']['cpu_ms']:.0f}): "
              f"×{rec['ratio_wall']:.2f} wall, ×{rec['ratio_cpu']:.2f} cpu", flush=True)
    # recompilation: parameters, then the camera
    from npr_mi.edges import LinesConfig

    cam = cams[0].with_resolution(res_list[0])
    fr.render(cam, "gooch", lines=lines)
    lines2 = LinesConfig(**{**lines.to_dict(), "line_weight": (2.0, 1.0), "crease": {"crease_angle": 35.0}})
    k_param = compiles(lambda: fr.render(cam, "gooch", params={"alpha": 0.3, "beta": 0.5, "b": 0.55},
                                         lines=lines2, light="dir:-0.5,-1,-0.6"))
    k_cam = compiles(lambda: fr.render(cams[1].with_resolution(res_list[0]), "gooch", lines=lines))
    k_res = compiles(lambda: fr.render(cams[2].with_resolution(res_list[0] + 32), "gooch", lines=lines))
    frozen = sys.modules["npr_mi.edges.creases"]._FROZEN
    return out, {"parameter_change": k_param, "camera_change": k_cam, "resolution_change": k_res,
                 "frozen_recordings": int(sum(v[0].n_recordings for v in frozen.values()))}


def accuracy(field, ds, views, lines, live=None):
    """Silhouette / crease P/R/F against the ground truth for both paths, and their line differences."""
    from npr_mi.edges import ScanConfig, lines_for_view
    from npr_mi.field.march import render_aovs
    from npr_mi.metrics.lines import line_prf

    bl = sys.modules["npr_frame_base.edges.lines"]
    bm = load_baseline().march
    n = min(views, len(ds))
    prf = {k: [] for k in ("new_silhouette", "old_silhouette", "new_crease", "old_crease", "live_silhouette",
                           "live_crease")}
    diff = {"silhouette": 0, "crease": 0}
    total = {"silhouette": 0, "crease": 0}
    for i in range(n):
        cam, gt = ds.cameras[i], ds.gt[i]
        a_new = render_aovs(field, cam, aovs=("depth", "opacity"))
        a_old = bm.render_aovs(field, cam, aovs=("depth", "opacity"))
        new = lines_for_view(field, cam, lines.edges, lines.creases, aovs=a_new)
        old = bl.lines_for_view(field, cam, lines.edges, lines.creases, aovs=a_old)
        if live is not None:
            live_lines, live_step = live
            a_live = render_aovs(field, cam, aovs=("depth", "opacity"), step=live_step)
            fast = lines_for_view(field, cam, live_lines.edges, live_lines.creases, aovs=a_live,
                                  scan_config=ScanConfig(**live_lines.scan))
            prf["live_silhouette"].append(line_prf(fast["silhouette_lines"], gt["silhouette"], tol=TOL))
            prf["live_crease"].append(line_prf(fast["crease_lines"], gt["crease"], tol=TOL))
        for kind, key in (("silhouette", "silhouette_lines"), ("crease", "crease_lines")):
            prf[f"new_{kind}"].append(line_prf(new[key], gt[kind], tol=TOL))
            prf[f"old_{kind}"].append(line_prf(old[key], gt[kind], tol=TOL))
            diff[kind] += int((new[key] ^ old[key]).sum())
            total[kind] += int(old[key].sum())
    rec = {k: {"precision": float(np.mean([p.precision for p in v])), "recall": float(np.mean([p.recall for p in v])),
               "F": float(np.mean([p.f for p in v]))} for k, v in prf.items() if v}
    rec["line_pixels_differing"] = diff
    rec["line_pixels_before"] = total
    rec["views"], rec["res"] = n, ds.cameras[0].width
    return rec


def print_summary(res):
    print(f"### NPR frame (gooch + scan-opacity + volume creases), {res['fit']}, baseline {res['baseline'][:8]}\n")
    print("| res | path | " + " | ".join(PARTS + ("other", "total")) + " | ×wall | ×cpu |")
    print("|---|---|" + "---|" * (len(PARTS) + 4))
    for r, rec in res["frames"].items():
        for key in ("old", "new"):
            cells = " | ".join(f"{rec[key][p]['wall_ms']:.1f}" for p in PARTS + ("other", "total"))
            ratio = f"{rec['ratio_wall']:.2f} | {rec['ratio_cpu']:.2f}" if key == "new" else " | "
            print(f"| {r}² | {'before' if key == 'old' else 'now'} | {cells} | {ratio} |")
    if all("live" in rec for rec in res["frames"].values()):
        for r, rec in res["frames"].items():
            cells = " | ".join(f"{rec['live'][p]['wall_ms']:.1f}" for p in PARTS + ("other", "total"))
            print(f"| {r}² | live | {cells} | {rec['old']['total']['wall_ms'] / rec['live']['total']['wall_ms']:.2f} "
                  f"| {rec['old']['total']['cpu_ms'] / rec['live']['total']['cpu_ms']:.2f} |")
        print(f"\nlive: {res['live']}")
    print("\nwall ms, medians of the warm frames; pixels differing (> ½ of an 8-bit step): "
          + ", ".join(f"{r}²: {rec['pixels_differing']}" for r, rec in res["frames"].items()))
    c = res["compiles"]
    print(f"\nkernels compiled: parameter change {c['parameter_change']}, camera change {c['camera_change']}, "
          f"new resolution {c['resolution_change']}; frozen recordings {c['frozen_recordings']}")
    a = res["accuracy"]
    if a:
        print(f"\nlines against the ground truth ({a['views']} views at {a['res']}², tol {TOL} px):")
        for k in ("silhouette", "crease"):
            o, n = a[f"old_{k}"], a[f"new_{k}"]
            print(f"- {k}: before P {o['precision']:.3f} R {o['recall']:.3f} F {o['F']:.3f}; "
                  f"now P {n['precision']:.3f} R {n['recall']:.3f} F {n['F']:.3f}; "
                  f"line pixels differing {a['line_pixels_differing'][k]} of {a['line_pixels_before'][k]}")
        if "live_silhouette" in a:
            for k in ("silhouette", "crease"):
                v = a.get(f"live_{k}")
                if v:
                    print(f"- {k}, live: P {v['precision']:.3f} R {v['recall']:.3f} F {v['F']:.3f}")


def main(argv=None):
    from npr_mi.data.parsers import load_dataset
    from npr_mi.edges import LinesConfig
    from npr_mi.field.io import load_field

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fit", required=True, help="a fitted field (fit.npz)")
    ap.add_argument("--dataset", required=True, help="its dataset (test cameras and ground-truth lines)")
    ap.add_argument("--res", default="128,256,512")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--views", type=int, default=8, help="test views for the line accuracy (0: skip)")
    ap.add_argument("--out", default=str(RESULTS / "frame.json"))
    args = ap.parse_args(argv)
    res_list = [int(r) for r in args.res.split(",")]
    field = load_field(args.fit)
    ds = load_dataset(args.dataset, "test", gt=args.views > 0, require_masks=False)
    lines = LinesConfig(edges="scan-opacity", creases="volume").validate()
    # a viewer's faster variant: scan slices and AOV march segments one voxel long (default: half a voxel)
    vs = float(np.min(field.voxel_size))
    live = (LinesConfig(edges="scan-opacity", creases="volume", scan={"step": vs}).validate(), vs)
    frames, comp = timings(field, ds.cameras, res_list, max(int(args.reps), 1), lines, live)
    acc = accuracy(field, ds, args.views, lines, live) if args.views > 0 else {}
    result = {"fit": str(args.fit), "dataset": str(args.dataset), "baseline": BASELINE_COMMIT,
              "live": "scan step and AOV march step = 1 voxel",
              "threads": int(dr.thread_count()), "frames": frames, "compiles": comp, "accuracy": acc}
    from npr_mi.utils import atomic_path
    from _report import print_and_save

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        Path(tmp).write_text(json.dumps(result, indent=2) + "\n")
    print_and_save(print_summary, result, out.with_suffix(".md"))


if __name__ == "__main__":
    main()
