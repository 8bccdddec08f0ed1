"""Normal estimators of a fitted field: build time against test-view normal error.

For each fitted field (default: the ``make demo`` fits ``out/demo``, ``out/fandisk`` and
``out/primitives``, each with its ``dataset/``) and, as the representation's floor, the
mesh of the scene voxelised at the same resolution, this measures the mean angular error of
the normal AOV over the ground-truth foreground of the 16 test views for:

* ``cubic`` — the gradient of σ's cubic B-spline (no normal grid);
* ``raw:B`` — the normal grid of σ smoothed by a Gaussian of ``B`` voxels;
* ``sat:S:B`` — the grid of the saturated occupancy ``min(σ/S, 1)`` smoothed by ``B`` voxels
  (what fits store, see :func:`npr_mi.field.normals.smoothed_normals`);
* ``bil:S:B:P:A:K`` — the crease-preserving grid (what band fits store,
  :func:`npr_mi.field.normals.filtered_normals`): the ``sat:S:B`` grid, then ``K`` passes of
  a bilateral filter of spatial σ ``P`` voxels and range ``A`` degrees over the surface's shell,
  which averages normals that face the same way and leaves creases alone;
* ``den:S:B0:B:P:A:K`` — the same passes (the shell and weights of the ``sat:S:B0`` occupancy) on
  the normals of σ itself blurred by ``B`` voxels instead of the saturated occupancy's (a
  benchmark-only candidate: ``results/normals_density.json``).

A fit with a sparse band is measured on its band's lattice (σ from
:meth:`~npr_mi.field.grid.Field.lattice_sigma`, the candidate written to the band's normal
atlas, blurs in lattice voxels) and its mesh is voxelised at the lattice's resolution.

The error is split into pixels within 2 px of a ground-truth silhouette/border line, of a
crease line, and the rest.  Writes ``benchmarks/results/normals.json`` and ``normals.png``
(``--results`` elsewhere, e.g. for the scenes not tuned on).  ``results/normals_band.json`` holds
the band candidates on default-preset band fits of spot, fandisk and primitives: the filter takes
fandisk from 12.22° to 10.06° (the mesh voxelised at the same lattice: 8.90° → 6.93°), primitives
6.19° → 5.41° (3.99° → 3.42°), spot 5.16° → 4.99°.  On spot the voxelised mesh at 256³ is no floor
(10.4°, against 4.6° at 128³ in ``normals.json``).  The ``bil`` rows of ``normals.json`` come from
an earlier, benchmark-only filter (range weight squared, radius 2, spatial σ 1.5 voxels, no
gradient weights) and are not reproduced by today's ``bil`` variants.

Run: ``python benchmarks/normals.py [--fits out/demo:spot out/fandisk:fandisk ...]``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NPR_MI_QUIET", "1")

import numpy as np  # noqa: E402
from scipy import ndimage  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import mitsuba as mi  # noqa: E402

import npr_mi  # noqa: E402,F401
from npr_mi.data import load_dataset  # noqa: E402
from npr_mi.field.normals import filtered_normals, smoothed_normals  # noqa: E402
from npr_mi.field.io import load_field  # noqa: E402
from npr_mi.field.march import render_aovs  # noqa: E402
from npr_mi.field.voxelize import field_from_mesh  # noqa: E402
from npr_mi.metrics import normal_mae  # noqa: E402
from npr_mi.utils import atomic_path  # noqa: E402

OUT = ROOT / "benchmarks" / "results"
VARIANTS = ["cubic", "raw:1", "raw:1.5", "raw:2", "sat:10:1.5", "sat:20:1", "sat:20:1.5",
            "sat:20:2", "sat:40:1.5", "sat:20:0.5", "bil:20:0.5:1.5:20:2", "bil:20:0.75:1.5:20:2",
            "bil:20:0.75:1.5:20:8"]
#: On a band's lattice (twice as fine as the 128³ grid): the former default (blur 0.75 of a 64³
#: grid, 3 lattice voxels), lighter blurs, and the filter the default now uses.
BAND_VARIANTS = ["sat:20:3", "sat:20:1.6", "bil:20:1.6:3:20:8", "bil:20:1.6:3:15:8", "bil:20:1.6:3:10:8",
                 "bil:20:1.2:3:15:8", "bil:20:1.6:3:15:5"]


def _density_filtered(sigma, sat, sat_blur, blur, spread, range_deg, passes):
    """``den`` candidates: the normals of σ itself (no saturation) under a light Gaussian of
    ``blur`` voxels, filtered over the shell of the saturated occupancy with its weights."""
    own = smoothed_normals(sigma, blur, dtype=np.float32)
    return filtered_normals(sigma, sat_blur, sat, spread, range_deg, passes, normal=own)


def _grid(field, sigma, variant):
    if variant == "cubic":
        return None
    parts = variant.split(":")
    if parts[0] == "den":
        return _density_filtered(sigma, *(float(p) for p in parts[1:6]), int(parts[6]))
    if parts[0] == "raw":
        return smoothed_normals(sigma, float(parts[1]))
    if parts[0] == "bil":
        return filtered_normals(sigma, float(parts[2]), float(parts[1]), float(parts[3]), float(parts[4]),
                                int(parts[5]))
    return smoothed_normals(sigma, float(parts[2]), sigma_sat=float(parts[1]))


def _errors(field, ds, views):
    """Mean normal error (degrees), pooled over views: the foreground, near silhouettes, near
    creases and elsewhere, with each region's share of the foreground."""
    pred, gt, masks = [], [], {k: [] for k in ("all", "silhouette", "crease", "rest")}
    for i in range(views):
        g = ds.gt[i]
        pred.append(render_aovs(field, ds.cameras[i], aovs=("normal",))["normal"])
        gt.append(g["normal"])
        fg = g["mask"] > 0.5
        none = np.zeros_like(fg)
        sil = ndimage.binary_dilation(g.get("silhouette", none) | g.get("border", none), iterations=2)
        cr = ndimage.binary_dilation(g.get("crease", none), iterations=2) & ~sil
        for k, m in (("all", fg), ("silhouette", fg & sil), ("crease", fg & cr), ("rest", fg & ~sil & ~cr)):
            masks[k].append(m)
    cat = lambda xs: np.concatenate(xs, axis=1)  # noqa: E731  (views side by side)
    pred, gt = cat(pred), cat(gt)
    n_fg = max(1, int(cat(masks["all"]).sum()))
    out = {}
    for k, ms in masks.items():
        m = cat(ms)
        out[k] = float(normal_mae(pred, gt, m)) if m.any() else None
        out[k + "_share"] = float(m.sum() / n_fg)
    return out


def run(fits, views: int, variants=None):
    rows = []
    for spec in fits:
        folder, scene = spec.split(":")
        folder = Path(folder)
        ds = load_dataset(folder / "dataset", "test")
        n = min(views, len(ds.cameras))
        fitted = load_field(folder / "fit.npz")
        band = fitted.band is not None
        res = max(fitted.band.shape) if band else fitted.resolution[0]
        mesh = field_from_mesh(mi.load_file(str(ROOT / "scenes" / f"{scene}.xml")), fitted.bbox_min,
                               fitted.bbox_max, res=res, sigma_max=200.0)
        for source, field in (("fit", fitted), ("mesh", mesh)):
            on_band = band and source == "fit"
            sigma = field.lattice_sigma() if on_band else field.sigma
            for variant in variants or (BAND_VARIANTS if band else VARIANTS):
                if on_band and variant == "cubic":
                    continue
                t0 = time.perf_counter()
                grid = _grid(field, sigma, variant)
                build = time.perf_counter() - t0
                if on_band:
                    field.band.set_dense("normal", grid)
                else:
                    field.normal = grid
                field.invalidate()
                t0 = time.perf_counter()
                err = _errors(field, ds, n)
                row = {"scene": scene, "source": source, "variant": variant, "build_s": build,
                       "eval_s": time.perf_counter() - t0, **err}
                rows.append(row)
                print(f"{scene:10s} {source:4s} {variant:11s} {err['all']:6.2f}°  "
                      f"(silhouette {err['silhouette']:.1f}, crease {err['crease'] or 0:.1f}, "
                      f"rest {err['rest']:.2f})  build {build:.2f} s", flush=True)
    return rows


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = sorted({r["scene"] for r in rows})
    fig, axes = plt.subplots(1, len(scenes), figsize=(4.5 * len(scenes), 3.6), squeeze=False)
    for ax, sc in zip(axes[0], scenes):
        for source, mark in (("fit", "o"), ("mesh", "x")):
            rr = [r for r in rows if r["scene"] == sc and r["source"] == source]
            ax.plot(range(len(rr)), [r["all"] for r in rr], mark + "-", label=source)
            ax.set_xticks(range(len(rr)), [r["variant"] for r in rr], rotation=60, fontsize=7)
        ax.set_title(sc)
        ax.set_ylabel("normal MAE (°)")
        ax.legend()
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fits", nargs="+",
                    default=["out/demo:spot", "out/fandisk:fandisk", "out/primitives:primitives"],
                    help="FOLDER:SCENE pairs; FOLDER holds fit.npz and dataset/")
    ap.add_argument("--views", type=int, default=16)
    ap.add_argument("--variants", nargs="+", default=None,
                    help="candidates to measure (default: the list for a dense or a band fit)")
    ap.add_argument("--results", default=str(OUT / "normals.json"),
                    help="JSON to write (the plot goes next to it as .png)")
    a = ap.parse_args(argv)
    fits = [f for f in a.fits if (Path(f.split(":")[0]) / "fit.npz").exists()]
    if not fits:
        sys.exit("normals: no fit found (run `make demo` or pass --fits FOLDER:SCENE)")
    rows = run(fits, a.views, a.variants)
    res = Path(a.results)
    res.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(res, suffix=".json") as tmp:
        Path(tmp).write_text(json.dumps({"rows": rows}, indent=1))
    plot(rows, res.with_suffix(".png"))


if __name__ == "__main__":
    main()
