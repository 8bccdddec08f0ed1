"""Silhouette detectors: accuracy (F at 1.5 px vs mesh ground truth), flicker and wall time.

Fields are voxelised from the meshes of ``scenes/{spot,fandisk,primitives}.xml`` (so detector
error is measured apart from fit error), seen from the dataset's test orbit (16 views, 256²,
radius 4.5, fov 45°, elevation 20°).  Detectors:

* ``sobel`` / ``canny`` — on the depth map rendered from the field (``render_aovs``), timed with
  and without that render;
* ``scan-sigma`` / ``scan-opacity`` — the volumetric scan of the field.

Also: F against σ_min ∈ {2, 4, 6, 8, 10} (σ scan) and α_min ∈ {0.05, …, 0.25} at A_min = 0.6
(opacity scan); F against the slice step; scan wall time at 256² and 512² (warm) and field lookups
per pixel against a fixed full-box sweep.  Optionally (``--fit FIT.npz:SCENE``) the same detector
comparison on a fitted field.

Creases (``--crease-fit FIT.npz:DATASET``, repeatable; ``--creases-only`` runs just this section and
writes ``benchmarks/results/edges_creases.json``): on a fitted field seen from its dataset's test
orbit, crease P/R/F at 1.5 px against the dataset's ground-truth crease PNGs, flicker across the
orbit and time per frame, for Sobel and Canny on the field's normal map and for the volume
detector (:func:`npr_mi.edges.creases.field_creases`) on the field's own normals, plus F against the
volume detector's ``offset`` (voxels) and ``crease_angle``.

Writes ``benchmarks/results/edges_time_vs_error.json`` and ``edges_time_vs_error.png``.
Run: ``python benchmarks/edges_time_vs_error.py [--views 16] [--res 256] [--quick]``.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("NPR_MI_QUIET", "1")

import numpy as np  # noqa: E402

import npr_mi  # noqa: E402,F401
import mitsuba as mi  # noqa: E402

from npr_mi.data import DatasetConfig  # noqa: E402

from npr_mi.demo import DEMO_RADIUS  # noqa: E402
from npr_mi.data.gt_lines import mesh_lines  # noqa: E402
from npr_mi.edges.creases import CreaseConfig, field_creases  # noqa: E402
from npr_mi.edges.image import depth_edges, normal_edges  # noqa: E402
from npr_mi.edges.scan import ScanConfig, scan  # noqa: E402
from npr_mi.field.march import render_aovs  # noqa: E402
from npr_mi.field.voxelize import field_from_mesh  # noqa: E402
from npr_mi.metrics.lines import flicker, line_prf  # noqa: E402
from npr_mi.utils import atomic_path, progress  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
SCENES = ("spot", "fandisk", "primitives")
TOL = 1.5
SIGMA_MINS = (2.0, 4.0, 6.0, 8.0, 10.0)
#: Mesh fields: σ_max per world unit (optical depth ~0.86 per voxel at 128³: dense inside) and a
#: shell a tenth of a voxel wide, so the field renders the mesh's outline (a wider shell puts the
#: field's own outline 1–2 px outside the mesh's at 256², for every detector alike).
SIGMA_MAX = 50.0
SHELL_VOXELS = 0.1
ALPHA_MINS = (0.05, 0.1, 0.15, 0.2, 0.25)


def load_scene(name: str):
    return mi.load_file(str(ROOT / "scenes" / f"{name}.xml"))


def view_depth(aov_depth, lines, line_depth):
    """Depth map for the flicker metric: the field's depth, with each detector's own line depths."""
    d = np.where(aov_depth > 0, aov_depth, np.nan).astype(np.float64)
    return np.where(lines & (line_depth > 0), line_depth, d)


def run_detectors(field, cams, gts, scan_cfgs: dict):
    """Per-detector mean F / P / R, flicker and timings over the views."""
    out = {}
    aovs, t_aov = [], []
    for c in cams:
        t = time.perf_counter()
        a = render_aovs(field, c, aovs=("depth", "normal", "opacity"))
        t_aov.append(time.perf_counter() - t)
        aovs.append(a)
    dets = {"sobel": None, "canny": None, **{k: v for k, v in scan_cfgs.items()}}
    for name, cfg in dets.items():
        lines, depths, times, prf = [], [], [], []
        for c, a, g in zip(cams, aovs, gts):
            t = time.perf_counter()
            if cfg is None:
                e = depth_edges(a["depth"], a["opacity"] > 0.5, method=name)
                ld = a["depth"]
            else:
                r = scan(field, c, config=cfg)
                e, ld = r.silhouette, r.depth
            times.append(time.perf_counter() - t)
            lines.append(e)
            depths.append(view_depth(a["depth"], e, ld))
            prf.append(line_prf(e, g["silhouette"], tol=TOL))
        prf = np.array(prf)
        rec = {"F": float(prf[:, 2].mean()), "precision": float(prf[:, 0].mean()),
               "recall": float(prf[:, 1].mean()), "F_min": float(prf[:, 2].min()),
               "flicker": float(flicker(lines, depths, cams, tol=TOL)),
               "time_s": float(np.median(times))}
        if cfg is None:
            rec["time_with_aov_s"] = float(np.median(np.array(times) + np.array(t_aov)))
        else:
            rec["time_with_aov_s"] = rec["time_s"]
            rec["config"] = cfg.to_dict()
        out[name] = rec
    for name in ("sobel", "canny"):  # creases from the field's normal map vs the mesh's creases
        prf = np.array([line_prf(normal_edges(a["normal"], a["opacity"] > 0.5, method=name, depth=a["depth"]),
                                 g["crease"], tol=TOL) for a, g in zip(aovs, gts)])
        out[f"crease-{name}"] = {"F": float(prf[:, 2].mean()), "precision": float(prf[:, 0].mean()),
                                 "recall": float(prf[:, 1].mean())}
    prf = np.array([line_prf(field_creases(field, c, a["depth"], a["opacity"] > 0.5).lines, g["crease"], tol=TOL)
                    for c, a, g in zip(cams, aovs, gts)])  # creases from the field's own normals
    out["crease-volume"] = {"F": float(prf[:, 2].mean()), "precision": float(prf[:, 0].mean()),
                            "recall": float(prf[:, 1].mean())}
    return out


CREASE_OFFSETS = (1.0, 1.5, 2.0, 3.0, 4.0)
CREASE_ANGLES = (20.0, 25.0, 30.0, 35.0, 40.0)


def _prf_rec(prf):
    prf = np.array(prf)
    return {"F": float(prf[:, 2].mean()), "precision": float(prf[:, 0].mean()),
            "recall": float(prf[:, 1].mean()), "F_min": float(prf[:, 2].min())}


def crease_detectors(field, cams, gts, cfg: CreaseConfig | None = None, sweep_views: int = 8) -> dict:
    """Crease P/R/F, flicker and ms per frame: Sobel / Canny on the normal map vs the volume detector.

    ``gts`` are the (H, W) bool ground-truth crease maps of ``cams``.  Times: the detector alone
    (``ms``) and with the AOV render it reads (``ms_with_aov``: normal+depth+opacity for the image
    detectors, depth+opacity for the volume one).
    """
    cfg = (cfg or CreaseConfig()).validate()
    aovs, t_full, t_dep = [], [], []
    for c in cams:
        t = time.perf_counter()
        aovs.append(render_aovs(field, c, aovs=("depth", "normal", "opacity")))
        t_full.append(time.perf_counter() - t)
        t = time.perf_counter()
        render_aovs(field, c, aovs=("depth", "opacity"))
        t_dep.append(time.perf_counter() - t)
    field_creases(field, cams[0], aovs[0]["depth"], aovs[0]["opacity"] > 0.5, config=cfg)  # warm
    out = {}
    for name in ("sobel", "canny", "volume"):
        lines, depths, times, prf, kinds = [], [], [], [], []
        for c, a, g in zip(cams, aovs, gts):
            m = a["opacity"] > 0.5
            t = time.perf_counter()
            if name == "volume":
                r = field_creases(field, c, a["depth"], m, config=cfg)
                e = r.lines
                kinds.append(r.kind[e])
            else:
                e = normal_edges(a["normal"], m, method=name, depth=a["depth"])
            times.append(time.perf_counter() - t)
            lines.append(e)
            depths.append(view_depth(a["depth"], e, a["depth"]))
            prf.append(line_prf(e, g, tol=TOL))
        rec = _prf_rec(prf)
        rec["flicker"] = float(flicker(lines, depths, cams, tol=TOL))
        rec["ms"] = 1e3 * float(np.median(times))
        aov_t = t_dep if name == "volume" else t_full
        rec["ms_with_aov"] = 1e3 * float(np.median(np.array(times) + np.array(aov_t)))
        if name == "volume":
            k = np.concatenate(kinds) if kinds else np.zeros(0)
            rec["ridge_fraction"] = float(np.mean(k > 0)) if k.size else 0.0
            rec["config"] = cfg.to_dict()
        out[name] = rec
    gt_depths = [view_depth(a["depth"], g, a["depth"]) for a, g in zip(aovs, gts)]
    out["ground-truth"] = {"flicker": float(flicker(gts, gt_depths, cams, tol=TOL))}
    idx = np.linspace(0, len(cams), min(sweep_views, len(cams)), endpoint=False).astype(int)
    sw = {"offset": {}, "crease_angle": {}}
    for off in CREASE_OFFSETS:
        sw["offset"][str(off)] = _prf_rec([line_prf(field_creases(
            field, cams[i], aovs[i]["depth"], aovs[i]["opacity"] > 0.5, config=cfg, offset=off).lines,
            gts[i], tol=TOL) for i in idx])
    for ang in CREASE_ANGLES:
        sw["crease_angle"][str(ang)] = _prf_rec([line_prf(field_creases(
            field, cams[i], aovs[i]["depth"], aovs[i]["opacity"] > 0.5, config=cfg, crease_angle=ang).lines,
            gts[i], tol=TOL) for i in idx])
    sw["along"], sw["normals"] = {}, {}
    for al in (1, 3):
        sw["along"][str(al)] = _prf_rec([line_prf(field_creases(
            field, cams[i], aovs[i]["depth"], aovs[i]["opacity"] > 0.5, config=cfg, along=al).lines,
            gts[i], tol=TOL) for i in idx])
    for nm in ("grid", "cubic") if field.has("normal") else ("cubic",):
        sw["normals"][nm] = _prf_rec([line_prf(field_creases(
            field, cams[i], aovs[i]["depth"], aovs[i]["opacity"] > 0.5, config=cfg, normals=nm).lines,
            gts[i], tol=TOL) for i in idx])
    sw["outline_margin"] = {}
    for om in (0, 1, 2, 3):  # every detector: the margin kept free of lines along outlines
        rec = {"volume": _prf_rec([line_prf(field_creases(
            field, cams[i], aovs[i]["depth"], aovs[i]["opacity"] > 0.5, config=cfg, outline_margin=om).lines,
            gts[i], tol=TOL) for i in idx])}
        for name in ("sobel", "canny"):
            rec[name] = _prf_rec([line_prf(normal_edges(aovs[i]["normal"], aovs[i]["opacity"] > 0.5, method=name,
                                                        depth=aovs[i]["depth"], outline_margin=om), gts[i], tol=TOL)
                                  for i in idx])
        sw["outline_margin"][str(om)] = rec
    out["sweep"] = sw
    return out


def crease_section(specs, views: int | None, cfg: CreaseConfig | None = None) -> dict:
    """:func:`crease_detectors` for each ``FIT.npz:DATASET`` spec, on the dataset's test split."""
    from npr_mi.data.parsers import load_dataset
    from npr_mi.field.io import load_field

    res = {}
    for spec in specs:
        path, ds_path = spec.rsplit(":", 1)
        ds = load_dataset(ds_path, "test")
        n = len(ds) if views is None else min(views, len(ds))
        cams, gts = ds.cameras[:n], [g["crease"] for g in ds.gt[:n]]
        field = load_field(path)
        rec = crease_detectors(field, cams, gts, cfg)
        rec["views"], rec["res"] = n, cams[0].width
        rec["normal_grid"] = bool(field.has("normal"))
        res[f"{Path(ds_path).name}:{Path(path).name}"] = rec
        print(f"creases {Path(ds_path).name}: " + ", ".join(
            f"{k} P={v['precision']:.3f} R={v['recall']:.3f} F={v['F']:.3f} flk={v['flicker']:.3f} "
            f"{v['ms']:.0f}ms" for k, v in rec.items() if isinstance(v, dict) and "F" in v)
            + f" | GT flicker {rec['ground-truth']['flicker']:.3f}")
        print("  sweep offset: " + ", ".join(f"{k}:{v['F']:.3f}" for k, v in rec["sweep"]["offset"].items())
              + " | crease_angle: " + ", ".join(f"{k}:{v['F']:.3f}" for k, v in rec["sweep"]["crease_angle"].items())
              + " | along: " + ", ".join(f"{k}:{v['F']:.3f}" for k, v in rec["sweep"]["along"].items())
              + " | normals: " + ", ".join(f"{k}:{v['F']:.3f}" for k, v in rec["sweep"]["normals"].items()))
        print("  sweep outline_margin (volume / sobel / canny): " + ", ".join(
            f"{k}:{v['volume']['F']:.3f}/{v['sobel']['F']:.3f}/{v['canny']['F']:.3f}"
            for k, v in rec["sweep"]["outline_margin"].items()))
    return res


def mean_f(field, cams, gts, cfg):
    return float(np.mean([line_prf(scan(field, c, config=cfg).silhouette, g["silhouette"], tol=TOL).f
                          for c, g in zip(cams, gts)]))


def _timed(field, cam, cfg, reps):
    scan(field, cam, config=cfg)  # warm (kernels compiled / cached)
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        r = scan(field, cam, config=cfg)
        ts.append(time.perf_counter() - t)
    return r, ts


def speed(field, cam, cfg, reps=5):
    """Warm scan time, and the fixed full-box sweep (same step, no skipping) as the baseline."""
    from dataclasses import replace

    r, ts = _timed(field, cam, cfg, reps)
    rb, tb = _timed(field, cam, replace(cfg, skip_empty=False), max(2, reps // 2))
    n = cam.width * cam.height
    return {"res": cam.width, "time_s": float(np.median(ts)), "time_min_s": float(np.min(ts)),
            "full_box_time_s": float(np.median(tb)), "speedup_vs_full_box": float(np.median(tb) / np.median(ts)),
            "same_silhouettes_as_full_box": int((r.silhouette ^ rb.silhouette).sum()),
            "lookups_per_pixel": r.lookups / n, "full_box_lookups_per_pixel": rb.lookups / n,
            "lookup_ratio": r.lookups / max(rb.lookups, 1), "n_slices": r.n_slices, "step": r.step}


def speed_section(field, cams) -> list:
    out = []
    for r_ in (256, 512):
        for mode in ("opacity", "sigma"):
            s = speed(field, cams[1].with_resolution(r_), ScanConfig(mode=mode))
            s["mode"] = mode
            out.append(s)
            print(f"  speed {r_}² {mode}: {s['time_s']*1e3:.0f} ms (full-box sweep "
                  f"{s['full_box_time_s']*1e3:.0f} ms, x{s['speedup_vs_full_box']:.1f}), "
                  f"{s['lookups_per_pixel']:.1f} lookups/px vs {s['full_box_lookups_per_pixel']:.1f}; "
                  f"{s['same_silhouettes_as_full_box']} px differ")
    return out


def plot(res: dict, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 3, figsize=(15, 8.5))
    marks = {"sobel": "s", "canny": "^", "scan-sigma": "o", "scan-opacity": "D"}
    for sc, r in res["detectors"].items():
        for det, v in r.items():
            if det not in marks:
                continue
            ax[0, 0].scatter(v["time_with_aov_s"], v["F"], marker=marks[det], label=f"{sc}/{det}")
            ax[0, 1].scatter(v["time_with_aov_s"], v["flicker"], marker=marks[det], label=f"{sc}/{det}")
    ax[0, 0].set(xscale="log", xlabel="wall time per view (s, incl. AOV render)", ylabel=f"F @ {TOL}px",
                 title="silhouette F vs time")
    ax[0, 1].set(xscale="log", xlabel="wall time per view (s)", ylabel="flicker", title="flicker vs time")
    ax[0, 0].axhline(0.9, color="k", lw=0.5, ls="--")
    ax[0, 0].legend(fontsize=6, ncol=2)
    for sc, r in res["sweeps"].items():
        ax[0, 2].plot(SIGMA_MINS, [r["sigma_min"][str(s)] for s in SIGMA_MINS], "o-", label=sc)
        ax[1, 0].plot(ALPHA_MINS, [r["alpha_min"][str(a)] for a in ALPHA_MINS], "o-", label=sc)
        st = sorted(r["step"].items(), key=lambda kv: float(kv[0]))
        ax[1, 1].plot(r["step_in_voxels"], [v for _, v in st], "o-", label=sc)
    ax[0, 2].set(xlabel="σ_min", ylabel="F", title="scan-sigma: F vs σ_min")
    ax[1, 0].set(xlabel="α_min (A_min = 0.6)", ylabel="F", title="scan-opacity: F vs α_min")
    ax[1, 1].set_xscale("log", base=2)
    ax[1, 1].set(xlabel="slice step (voxels of the 128³ field)", ylabel="F", title="scan-opacity: F vs step")
    for a in (ax[0, 2], ax[1, 0], ax[1, 1]):
        a.legend(fontsize=7)
    sp = res["speed"]
    ax[1, 2].bar([f"{s['res']}² opacity" if s["mode"] == "opacity" else f"{s['res']}² sigma" for s in sp],
                 [s["time_s"] for s in sp])
    ax[1, 2].set(ylabel="s (warm, median)", title="scan time")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--views", type=int, default=16)
    p.add_argument("--res", type=int, default=256)
    p.add_argument("--grid", type=int, default=128, help="voxels per axis of the mesh fields")
    p.add_argument("--sweep-views", type=int, default=8)
    p.add_argument("--scenes", default=",".join(SCENES))
    p.add_argument("--fit", action="append", default=[], help="FIT.npz:SCENE — also run on a fitted field")
    p.add_argument("--fit-res", type=int, default=None, help="image size for the fitted fields (default --res)")
    p.add_argument("--quick", action="store_true", help="4 views, no sweeps (a smoke run)")
    p.add_argument("--crease-fit", action="append", default=[], metavar="FIT.npz:DATASET",
                   help="crease detectors on a fitted field against its dataset's ground-truth creases")
    p.add_argument("--creases-only", action="store_true",
                   help="run only the crease section (--crease-fit) and write edges_creases.json")
    p.add_argument("--only-speed", action="store_true",
                   help="re-measure only the scan timings (spot) and update them in --out")
    p.add_argument("--out", default=str(RESULTS / "edges_time_vs_error.json"))
    a = p.parse_args(argv)
    views = 4 if a.quick else a.views
    if a.creases_only:
        if not a.crease_fit:
            p.error("--creases-only needs at least one --crease-fit FIT.npz:DATASET")
        out = Path(a.out) if a.out != str(RESULTS / "edges_time_vs_error.json") else RESULTS / "edges_creases.json"
        res = {"setup": {"views": views, "tol_px": TOL, "crease_config": CreaseConfig().to_dict()},
               "creases": crease_section(a.crease_fit, views)}
        with atomic_path(out) as tmp:
            tmp.write_text(json.dumps(res, indent=2))
        print(f"wrote {out}")
        return
    cfgd = DatasetConfig(test_views=views, res=a.res, radius=DEMO_RADIUS)
    cams = cfgd.cameras("test")
    scan_cfgs = {"scan-sigma": ScanConfig(mode="sigma"), "scan-opacity": ScanConfig(mode="opacity")}
    res = {"setup": {"views": views, "res": a.res, "grid": a.grid, "tol_px": TOL, "orbit": {
        "radius": cfgd.radius, "fov_deg": cfgd.fov_deg, "elevation_deg": cfgd.elevation_deg}},
        "field": {"sigma_max": SIGMA_MAX, "shell_voxels": SHELL_VOXELS, "bbox": [-1.1, 1.1]},
        "detectors": {}, "sweeps": {}, "speed": [], "fitted": {}}
    if a.only_speed:
        out = Path(a.out)
        old = json.loads(out.read_text()) if out.is_file() else res
        scene = load_scene("spot")
        field = field_from_mesh(scene, res=a.grid, sigma_max=SIGMA_MAX, shell=SHELL_VOXELS * 2.2 / a.grid)
        old["speed"] = speed_section(field, cams)
        with atomic_path(out) as tmp:
            tmp.write_text(json.dumps(old, indent=2))
        if old.get("sweeps"):
            plot(old, out.with_suffix(".png"))
        print(f"wrote {out}")
        return
    sweep_idx = np.linspace(0, views, min(a.sweep_views, views), endpoint=False).astype(int)
    for sc in progress([x for x in a.scenes.split(",") if x], desc="scenes"):
        scene = load_scene(sc)
        t = time.perf_counter()
        field = field_from_mesh(scene, res=a.grid, sigma_max=SIGMA_MAX, shell=SHELL_VOXELS * 2.2 / a.grid)
        t_vox = time.perf_counter() - t
        gts = [mesh_lines(scene, c, crease_deg=30.0) for c in cams]
        det = run_detectors(field, cams, gts, scan_cfgs)
        det["ground-truth"] = {"flicker": float(flicker([g["silhouette"] for g in gts],
                                                        [g["depth"] for g in gts], cams, tol=TOL))}
        gt_flk = det.pop("ground-truth")
        res["detectors"][sc] = det
        res.setdefault("gt_flicker", {})[sc] = gt_flk["flicker"]
        res.setdefault("voxelize_s", {})[sc] = t_vox
        print(f"{sc}: " + ", ".join(f"{k} F={v['F']:.3f} flk={v['flicker']:.3f} t={v['time_with_aov_s']*1e3:.0f}ms"
                                    for k, v in det.items() if "flicker" in v)
              + f" | GT flicker {gt_flk['flicker']:.3f} | creases: "
              + ", ".join(f"{k} F={v['F']:.3f}" for k, v in det.items() if k.startswith("crease")))
        if a.quick:
            continue
        sc_cams = [cams[i] for i in sweep_idx]
        sc_gts = [gts[i] for i in sweep_idx]
        sw = {"sigma_min": {}, "alpha_min": {}, "step": {}}
        for s in SIGMA_MINS:
            sw["sigma_min"][str(s)] = mean_f(field, sc_cams, sc_gts, ScanConfig(mode="sigma", sigma_min=s))
        for al in ALPHA_MINS:
            sw["alpha_min"][str(al)] = mean_f(field, sc_cams, sc_gts, ScanConfig(alpha_min=al))
        vox = float(np.min(field.voxel_size))
        for k in (0.125, 0.25, 0.5, 1.0, 2.0, 4.0):
            sw["step"][f"{k * vox:.5g}"] = mean_f(field, sc_cams, sc_gts, ScanConfig(step=k * vox))
        sw["step_in_voxels"] = [0.125, 0.25, 0.5, 1.0, 2.0, 4.0]
        res["sweeps"][sc] = sw
        print(f"  sweeps {sc}: " + json.dumps({k: v for k, v in sw.items() if k != "step_in_voxels"}))
        if sc == "spot":
            res["speed"] = speed_section(field, cams)
    for spec in a.fit:
        from npr_mi.field.io import load_field

        path, sc = spec.rsplit(":", 1)
        field = load_field(path)
        scene = load_scene(sc)
        fcams = DatasetConfig(test_views=views, res=a.fit_res or a.res, radius=DEMO_RADIUS).cameras("test")
        gts = [mesh_lines(scene, c, crease_deg=30.0) for c in fcams]
        rec = run_detectors(field, fcams, gts, scan_cfgs)
        rec["res"] = fcams[0].width
        rec["sigma_max_field"] = float(np.max(field.sigma))
        rec["sweep_sigma_min"] = {str(s_): mean_f(field, fcams, gts, ScanConfig(mode="sigma", sigma_min=s_))
                                  for s_ in SIGMA_MINS}
        rec["sweep_alpha_min"] = {str(al): mean_f(field, fcams, gts, ScanConfig(alpha_min=al)) for al in ALPHA_MINS}
        res["fitted"][f"{sc}:{Path(path).name}"] = rec
        print(f"fitted {sc}: " + json.dumps(rec))
    if a.crease_fit:
        res["creases"] = crease_section(a.crease_fit, views)
    out = Path(a.out)
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps(res, indent=2))
    if res["sweeps"]:
        plot(res, out.with_suffix(".png"))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
