"""Where along a ray its normal is read: normal error and time of the normal AOV against ``q``.

The normal AOV (:func:`npr_mi.field.march.render_aovs`) reads a ray's normal where its opacity
first reaches ``q`` (``normal_opacity``; default :data:`npr_mi.field.march.NORMAL_OPACITY`), and
``None`` gives the opacity-weighted mean of the normals of all its samples, the definition before.
For each fitted field this renders the normal AOV of the dataset's test views for each ``q`` and
measures the mean angular error against the ground-truth normals over the foreground, split as in
``benchmarks/normals.py`` into pixels within 2 px of a silhouette/border line, of a crease line,
and the rest, with the wall time per frame (warm, the normal AOV alone).

Fits are given as ``ROLE:FIT.npz:DATASET`` (``ROLE``: ``tuning`` for the scenes the default was
chosen on, ``held-out`` for the others), so the report keeps them apart.  Writes
``benchmarks/results/normal_opacity.json`` (``--results`` elsewhere) and a plot next to it.

Run::

    python benchmarks/normal_opacity.py [--fits tuning:out/demo/fit.npz:out/demo/dataset ...] \\
        [--levels none,0.05,0.1,0.15,0.2,0.25] [--views 16]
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

import npr_mi  # noqa: E402,F401
from npr_mi.data import load_dataset  # noqa: E402
from npr_mi.field.io import load_field  # noqa: E402
from npr_mi.field.march import NORMAL_OPACITY, check_normal_opacity, render_aovs  # noqa: E402
from npr_mi.metrics import normal_mae  # noqa: E402
from npr_mi.utils import atomic_path  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
LEVELS = (None, 0.05, 0.1, 0.15, 0.2, 0.25)
REGIONS = ("all", "silhouette", "crease", "rest")


def regions(gt: dict) -> dict:
    """Foreground masks of one view: all, near silhouettes/borders, near creases, the rest."""
    fg = gt["mask"] > 0.5
    none = np.zeros_like(fg)
    sil = ndimage.binary_dilation(gt.get("silhouette", none) | gt.get("border", none), iterations=2)
    cr = ndimage.binary_dilation(gt.get("crease", none), iterations=2) & ~sil
    return {"all": fg, "silhouette": fg & sil, "crease": fg & cr, "rest": fg & ~sil & ~cr}


def measure(field, ds, views: int, levels) -> list[dict]:
    """One row per level: error per region (degrees), region shares, ms per frame."""
    n = min(views, len(ds.cameras))
    masks = [regions(ds.gt[i]) for i in range(n)]
    gt = np.concatenate([ds.gt[i]["normal"] for i in range(n)], axis=1)
    render_aovs(field, ds.cameras[0], aovs=("normal",))  # compile outside the timings
    rows = []
    for q in levels:
        render_aovs(field, ds.cameras[0], aovs=("normal",), normal_opacity=q)
        pred, t = [], 0.0
        for i in range(n):
            t0 = time.perf_counter()
            pred.append(render_aovs(field, ds.cameras[i], aovs=("normal",), normal_opacity=q)["normal"])
            t += time.perf_counter() - t0
        pred = np.concatenate(pred, axis=1)
        row = {"normal_opacity": q, "ms_per_frame": 1e3 * t / n}
        n_fg = max(1, int(sum(m["all"].sum() for m in masks)))
        for k in REGIONS:
            m = np.concatenate([mm[k] for mm in masks], axis=1)
            row[k] = float(normal_mae(pred, gt, m)) if m.any() else None
            row[k + "_share"] = float(m.sum() / n_fg)
        rows.append(row)
    return rows


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, r in report["fits"].items():
        lv = [row for row in r["rows"] if row["normal_opacity"] is not None]
        base = next(row for row in r["rows"] if row["normal_opacity"] is None)
        style = "-" if r["role"] == "tuning" else "--"
        ln, = ax.plot([row["normal_opacity"] for row in lv], [row["all"] for row in lv], style, marker="o",
                      label=f"{r['scene']} ({r['role']})")
        ax.scatter([0.0], [base["all"]], color=ln.get_color(), marker="x")
    ax.axvline(NORMAL_OPACITY, color="0.6", lw=0.8)
    ax.set_xlabel("opacity q at which the normal is read (x at 0: the weighted mean)")
    ax.set_ylabel("normal MAE (°), 16 test views")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fits", nargs="+", metavar="ROLE:FIT.npz:DATASET",
                    default=[f"tuning:out/{d}/fit.npz:out/{d}/dataset" for d in ("demo", "fandisk", "primitives")],
                    help="default: the fits of benchmarks/normals.py (out/demo, out/fandisk, out/primitives)")
    ap.add_argument("--levels", default=",".join("none" if q is None else str(q) for q in LEVELS))
    ap.add_argument("--views", type=int, default=16)
    ap.add_argument("--results", type=Path, default=RESULTS / "normal_opacity.json")
    a = ap.parse_args(argv)
    levels = []
    for s in a.levels.split(","):
        s = s.strip().lower()
        levels.append(None if s in ("none", "mean") else check_normal_opacity(s))
    if None not in levels:
        levels.insert(0, None)
    report = {"setup": {"views": a.views, "levels": levels, "default": NORMAL_OPACITY}, "fits": {}}
    for spec in a.fits:
        try:
            role, fit, dataset = spec.split(":", 2)
        except ValueError:
            ap.error(f"--fits: expected ROLE:FIT.npz:DATASET, got {spec!r}")
        if role not in ("tuning", "held-out"):
            ap.error(f"--fits: ROLE must be tuning or held-out, got {role!r}")
        ds = load_dataset(dataset, "test")
        rows = measure(load_field(fit), ds, a.views, levels)
        scene = Path(dataset).name
        report["fits"][f"{scene}:{Path(fit).name}"] = {"scene": scene, "role": role, "rows": rows}
        print(scene, role, " | ".join(f"q={r['normal_opacity']}: {r['all']:.2f}° (sil {r['silhouette']:.2f}, "
                                      f"rest {r['rest']:.2f}) {r['ms_per_frame']:.0f} ms" for r in rows), flush=True)
    for role in ("tuning", "held-out"):
        fits = [r for r in report["fits"].values() if r["role"] == role]
        if fits:
            report[f"sum_{role}"] = {str(q): float(sum(r["rows"][j]["all"] for r in fits))
                                     for j, q in enumerate(levels)}
    a.results.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(a.results) as tmp:
        Path(tmp).write_text(json.dumps(report, indent=1))
    plot(report, a.results.with_suffix(".png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
