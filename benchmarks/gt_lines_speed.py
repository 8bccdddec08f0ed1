"""Speed of ground-truth mesh lines: one 256² view of the Stanford bunny (~70k faces).

Target: under 1 s per view once warm.  Measures, in one process:

* ``cold``: the first view (edge adjacency of the mesh + ray-test kernel compile);
* ``new_mesh``: a view after dropping the adjacency cache (kernel warm, adjacency rebuilt);
* ``warm``: views of an orbit with everything cached (median, min, max);
* ``baseline``: a 1-spp depth AOV render of the same view with Mitsuba (``aov`` integrator),
  so the ratio ``warm / baseline`` says what the lines cost against one primary-ray pass.

Writes ``benchmarks/results/gt_lines_speed.json`` and ``.png`` (per-view times and one line map).

Usage: ``python benchmarks/gt_lines_speed.py [--res 256] [--views 8] [--mesh PATH]``
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np

import npr_mi  # noqa: F401  (selects the variant)
import mitsuba as mi

from npr_mi.data import orbit_cameras
from npr_mi.data import gt_lines
from npr_mi.data.gt_lines import mesh_lines
from npr_mi.utils import atomic_path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MESH = ROOT.parent / "shared" / "models" / "stanford-bunny.obj"


def normalised_scene(path: Path):
    """The OBJ at ``path`` scaled and centred so its bounding box fits [-1, 1]^3 (longest side 2)."""
    raw = mi.load_dict({"type": "obj", "filename": str(path)})
    bb = raw.bbox()
    lo, hi = np.array(bb.min, dtype=np.float64), np.array(bb.max, dtype=np.float64)
    s = 2.0 / float((hi - lo).max())
    c = 0.5 * (lo + hi)
    to_world = mi.ScalarTransform4f().scale([s, s, s]) @ mi.ScalarTransform4f().translate((-c).tolist())
    scene = mi.load_dict({"type": "scene", "mesh": {"type": "obj", "filename": str(path), "to_world": to_world}})
    return scene, raw.face_count(), raw.vertex_count()


def timed(fn, *a, **kw):
    t = time.perf_counter()
    out = fn(*a, **kw)
    return out, time.perf_counter() - t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--mesh", type=Path, default=DEFAULT_MESH)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "gt_lines_speed.json")
    args = ap.parse_args(argv)
    if not args.mesh.is_file():
        raise SystemExit(f"--mesh: {args.mesh}: no such file")

    scene, n_faces, n_verts = normalised_scene(args.mesh)
    cams = orbit_cameras(args.views, 4.5, math.radians(45.0), args.res, elevation_deg=20.0)

    first, t_cold = timed(mesh_lines, scene, cams[0])
    gt_lines._CACHE.clear()
    _, t_new_mesh = timed(mesh_lines, scene, cams[0])
    warm, outs = [], []
    for cam in cams:
        out, t = timed(mesh_lines, scene, cam)
        warm.append(t)
        outs.append(out)

    # baseline: one primary-ray pass of the same view through Mitsuba
    integ = mi.load_dict({"type": "aov", "aovs": "dd.y:depth"})
    sensors = [c.sensor(spp=1) for c in cams[:3]]
    mi.render(scene, sensor=sensors[0], integrator=integ, spp=1)          # compile
    base = []
    for s in sensors:
        _, t = timed(lambda: np.asarray(mi.render(scene, sensor=s, integrator=integ, spp=1)))
        base.append(t)

    me = gt_lines._cached_adjacency(
        np.asarray(scene.shapes()[0].vertex_positions_buffer(), np.float32).reshape(-1, 3),
        np.asarray(scene.shapes()[0].faces_buffer(), np.uint32).reshape(-1, 3), 1e-6)
    counts = {k: [int(o[k].sum()) for o in outs] for k in ("silhouette", "crease", "border")}
    t_warm = float(np.median(warm))
    t_base = float(np.median(base))
    result = {
        "benchmark": "gt_lines_speed",
        "mesh": args.mesh.name, "faces": int(n_faces), "vertices": int(n_verts),
        "welded_vertices": int(len(me.vertices)), "edges": int(len(me.edges)),
        "res": args.res, "views": args.views, "variant": mi.variant(),
        "machine": {"platform": platform.platform(), "processor": platform.processor()},
        "seconds": {"cold_first_view": t_cold, "new_mesh_view": t_new_mesh,
                    "warm_median": t_warm, "warm_min": float(np.min(warm)), "warm_max": float(np.max(warm)),
                    "warm_per_view": [float(t) for t in warm],
                    "baseline_depth_render_1spp": t_base},
        "ratio_warm_to_baseline": t_warm / t_base,
        "target_seconds": 1.0, "meets_target": bool(max(warm) < 1.0),
        "line_pixels": counts,
    }
    with atomic_path(args.out) as tmp:
        tmp.write_text(json.dumps(result, indent=2))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 4))
    ax[0].bar(range(len(warm)), warm, color="tab:blue", label="mesh_lines (warm)")
    ax[0].axhline(t_base, color="tab:gray", ls="--", label="1-spp depth render")
    ax[0].axhline(1.0, color="tab:red", ls=":", label="target 1 s")
    ax[0].set_yscale("log")
    ax[0].set_xlabel("view")
    ax[0].set_ylabel("seconds")
    ax[0].set_title(f"{args.mesh.stem}, {n_faces} faces, {args.res}²")
    ax[0].legend(fontsize=8)
    img = np.zeros((args.res, args.res, 3))
    img[outs[0]["silhouette"]] = (1.0, 0.2, 0.2)
    img[outs[0]["crease"]] = (0.2, 0.9, 0.2)
    img[outs[0]["border"]] = (0.3, 0.5, 1.0)
    ax[1].imshow(img)
    ax[1].set_title("view 0: silhouette / crease / border")
    ax[1].axis("off")
    fig.tight_layout()
    png = args.out.with_suffix(".png")
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)

    print(f"gt_lines_speed: {args.mesh.name} {n_faces} faces, {args.res}^2: cold {t_cold:.3f} s, "
          f"new mesh {t_new_mesh:.3f} s, warm median {t_warm:.3f} s (max {max(warm):.3f} s), "
          f"baseline depth render {t_base:.3f} s, ratio {t_warm / t_base:.2f}; "
          f"target < 1 s: {'met' if result['meets_target'] else 'MISSED'} -> {args.out}")
    return result


if __name__ == "__main__":
    main()
