"""Occluding contours inside the outline: the silhouette scan and Canny on mesh-voxelised fields.

The ceiling of interior-contour recall for a field-based detector: each scene's meshes are
voxelised (:func:`npr_mi.field.voxelize.field_from_mesh`) at 128³ and 256³ and seen from a test
orbit (the demo's framing); the scan (opacity mode, default settings) and Canny on the field's depth
map are scored with :func:`npr_mi.metrics.contours.contour_scores` against the mesh's occluding
contours plus its border lines (open surfaces), split into the outline band and the interior.
``bricks`` is the tuning scene of the fine-geometry work, ``truss`` is held out, ``spot`` the
single-part reference.

Writes ``benchmarks/results/contours.json`` and a markdown table (``contours.md``).

With ``--fits NAME=FIT.npz:SCENE:DATASET ...`` it scores fitted fields instead, from their
dataset's first test views (e.g. the dense fit against the one with the sparse band).

Usage::

    python benchmarks/contours.py [--scenes bricks,truss,spot] [--grids 128,256] [--views 8] [--res 256]
    python benchmarks/contours.py --fits dense=d.npz:bricks:DS band=b.npz:bricks:DS --out R.json
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NPR_MI_QUIET", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

import npr_mi  # noqa: E402,F401
import mitsuba as mi  # noqa: E402

from benchmarks._report import print_and_save  # noqa: E402
from npr_mi.data import DatasetConfig  # noqa: E402
from npr_mi.data.groundtruth import material_table, render_gt  # noqa: E402
from npr_mi.data.gt_lines import mesh_lines  # noqa: E402
from npr_mi.demo import DEMO_RADIUS  # noqa: E402
from npr_mi.edges.image import depth_edges  # noqa: E402
from npr_mi.edges.scan import ScanConfig, scan  # noqa: E402
from npr_mi.field.march import render_aovs  # noqa: E402
from npr_mi.field.voxelize import field_from_mesh  # noqa: E402
from npr_mi.metrics.contours import contour_scores  # noqa: E402
from npr_mi.utils import atomic_path  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
SIGMA_MAX = 50.0       # per world unit, as benchmarks/edges_time_vs_error.py
SHELL_VOXELS = 0.1


def _mean(scores: list, cls: str) -> dict:
    keys = ("precision", "recall", "f")
    out = {k: float(np.mean([s[cls][k] for s in scores])) for k in keys}
    out["n_gt"] = int(sum(s[cls]["n_gt"] for s in scores))
    out["empty_views"] = int(sum(s[cls]["empty"] for s in scores))
    return out


def run(scene_name: str, grid: int, cams, field=None) -> dict:
    scene = mi.load_file(str(ROOT / "scenes" / f"{scene_name}.xml"))
    t = time.perf_counter()
    if field is None:
        field = field_from_mesh(scene, res=grid, sigma_max=SIGMA_MAX, shell=SHELL_VOXELS * 2.2 / grid)
    t_vox = time.perf_counter() - t
    materials = material_table(scene)
    scores = {"scan-opacity": [], "canny": []}
    times = {"scan-opacity": [], "canny": []}
    for c in cams:
        g = mesh_lines(scene, c, crease_deg=30.0)
        gt = g["silhouette"] | g.get("border", np.zeros_like(g["silhouette"]))
        mask = render_gt(scene, c, materials)["mask"] > 0.5
        t = time.perf_counter()
        r = scan(field, c, config=ScanConfig(mode="opacity"))
        times["scan-opacity"].append(time.perf_counter() - t)
        t = time.perf_counter()
        a = render_aovs(field, c, aovs=("depth", "opacity"))
        e = depth_edges(a["depth"], a["opacity"] > 0.5, method="canny")
        times["canny"].append(time.perf_counter() - t)
        scores["scan-opacity"].append(contour_scores(r.silhouette, gt, mask))
        scores["canny"].append(contour_scores(e, gt, mask))
    return {"grid": grid, "voxelize_s": t_vox, "detectors": {
        d: {"all": _mean(s, "all"), "outline": _mean(s, "outline"), "interior": _mean(s, "interior"),
            "time_ms": 1e3 * float(np.median(times[d]))} for d, s in scores.items()}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", default="bricks,truss,spot")
    p.add_argument("--grids", default="128,256")
    p.add_argument("--views", type=int, default=8)
    p.add_argument("--res", type=int, default=256)
    p.add_argument("--out", default=str(RESULTS / "contours.json"))
    p.add_argument("--fits", nargs="+", default=None, metavar="NAME=FIT.npz:SCENE:DATASET",
                   help="score fitted fields from their dataset's test views instead")
    a = p.parse_args(argv)
    if a.fits:
        return _fits(a)
    cams = DatasetConfig(test_views=a.views, res=a.res, radius=DEMO_RADIUS).cameras("test")
    res = {"setup": {"views": a.views, "res": a.res, "tol_px": 1.5, "radius": DEMO_RADIUS,
                     "sigma_max": SIGMA_MAX, "shell_voxels": SHELL_VOXELS,
                     "gt": "mesh occluding contours + border lines; outline band = 1.5 px of the mask boundary"},
           "runs": {}}
    rows = []
    for sc in [s for s in a.scenes.split(",") if s]:
        for grid in [int(g) for g in a.grids.split(",") if g]:
            r = run(sc, grid, cams)
            res["runs"][f"{sc}@{grid}"] = r
            for d, v in r["detectors"].items():
                rows.append([sc, grid, d] + [f"{v[c][k]:.3f}" for c in ("interior", "outline", "all")
                                             for k in ("precision", "recall", "f")] + [f"{v['time_ms']:.0f}"])
            print(f"{sc}@{grid}: " + ", ".join(
                f"{d} interior P {v['interior']['precision']:.2f} R {v['interior']['recall']:.2f}"
                for d, v in r["detectors"].items()), flush=True)
    out = Path(a.out)
    _write(out, res, ["scene", "grid"], rows, "mesh-voxelised fields")
    return 0


def _write(out: Path, res: dict, first: list, rows: list, what: str) -> None:
    """The JSON ``res`` and the markdown table of ``rows`` (columns ``first`` + detector and scores)."""
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps(res, indent=2) + "\n")
    head = first + ["detector", "int P", "int R", "int F", "out P", "out R", "out F", "all P", "all R",
                    "all F", "ms"]

    def table(rows):
        print(f"Interior vs outline contours ({what}, 1.5 px)\n")
        print("| " + " | ".join(head) + " |")
        print("|" + "---|" * len(head))
        for r in rows:
            print("| " + " | ".join(str(x) for x in r) + " |")

    print_and_save(table, rows, out.with_suffix(".md"))
    print(f"wrote {out}")


def _fits(a) -> int:
    from npr_mi.data import load_dataset
    from npr_mi.field.io import load_field

    res, rows = {"setup": {"views": a.views, "tol_px": 1.5, "gt": "mesh occluding contours + border lines"},
                 "runs": {}}, []
    for spec in a.fits:
        name, rest = spec.split("=", 1)
        fit, scene, ds = rest.split(":")
        field = load_field(fit)
        cams = load_dataset(ds, "test").cameras[:a.views]
        grid = max(field.band.shape if field.band is not None else field.resolution)  # along the largest side
        r = run(scene, grid, cams, field=field)
        r["fit"] = fit
        res["runs"][name] = r
        for d, v in r["detectors"].items():
            rows.append([name, grid, d] + [f"{v[c][k]:.3f}" for c in ("interior", "outline", "all")
                                           for k in ("precision", "recall", "f")] + [f"{v['time_ms']:.0f}"])
            print(f"{name}: {d} all F {v['all']['f']:.3f}, interior P {v['interior']['precision']:.2f} "
                  f"R {v['interior']['recall']:.2f}", flush=True)
    _write(Path(a.out), res, ["fit", "lattice"], rows, "fitted fields")
    return 0


if __name__ == "__main__":
    sys.exit(main())
