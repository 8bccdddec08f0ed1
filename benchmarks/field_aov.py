"""Speed and accuracy of field AOV rendering (``npr_mi.field.march.render_aovs`` / ``field_aov``).

Measures, in one process, on a voxelised sphere (64³, radius 0.6, ramp profile) whose depth and
normals are known analytically:

* ms per frame at 128² and 256² for each AOV subset (each AOV alone, depth+normal, all five),
  with and without occupancy skipping; ratios against the baseline (all AOVs, no skipping)
  measured in the same process;
* the lookups traced into each kernel (``Field.lookups``): the proof that a depth-only request
  does no albedo, roughness or normal work;
* the work per ray with and without skipping (loop iterations, σ reads), which does not
  depend on the machine's load;
* trilinear-gradient against cubic-gradient normals: time and angular error;
* a step sweep (0.25–2 voxels): time against depth and normal error (run time against error).

Timings are the best of several renders after a warm-up (which includes compilation); the
machine's two cores may be shared, so compare ratios rather than absolute numbers.
The ``field_aov`` plugin through ``mi.render`` is timed beside ``render_aovs`` (same kernel).
Writes ``benchmarks/results/field_aov.json`` and ``field_aov.png``.
Run: ``python benchmarks/field_aov.py [--reps 5]``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("NPR_MI_QUIET", "1")

import npr_mi  # noqa: E402,F401
import mitsuba as mi  # noqa: E402

from npr_mi.data.cameras import Camera, look_at  # noqa: E402
from npr_mi.field.march import AOVS, camera_rays, default_step, march, render_aovs  # noqa: E402
from npr_mi.field.voxelize import field_from_sdf, sphere_sdf  # noqa: E402
from npr_mi.utils import atomic_path  # noqa: E402

RADIUS = 0.6
SUBSETS = [("depth",), ("opacity",), ("normal",), ("albedo",), ("roughness",), ("depth", "normal"), AOVS]


def _time(fn, reps: int) -> tuple[float, object]:
    """Best of ``reps`` timed calls after a warm-up (the minimum is the least disturbed by other load)."""
    out = fn()  # warm-up (compiles)
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.min(ts)), out


def _errors(out, cam):
    o, d = cam.rays()
    b = np.sum(o * d, -1)
    imp = np.sqrt(np.maximum(np.sum(o * o, -1) - b * b, 0))
    t = -b - np.sqrt(np.maximum(RADIUS ** 2 - imp ** 2, 0))
    inner = imp < 0.9 * RADIUS
    res = {}
    if "depth" in out:
        rel = np.abs(out["depth"][inner] - t[inner]) / t[inner]
        res["depth_rel_err_median"] = float(np.median(rel))
        res["depth_rel_err_p95"] = float(np.percentile(rel, 95))
    if "normal" in out:
        n = (o + d * t[..., None]) / RADIUS
        ang = np.degrees(np.arccos(np.clip(np.sum(out["normal"][inner] * n[inner], -1), -1, 1)))
        res["normal_err_deg_mean"] = float(ang.mean())
        res["normal_err_deg_p95"] = float(np.percentile(ang, 95))
    return res


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--res", type=int, default=64, help="field resolution")
    args = ap.parse_args(argv)

    field = field_from_sdf(sphere_sdf(radius=RADIUS), res=args.res, sigma_max=1000.0, profile="ramp",
                           roughness=0.3)
    field.update_occupancy()
    result = {"field": {"res": args.res, "profile": "ramp", "sigma_max": 1000.0,
                        "occupied_fraction": float(field.occupancy.mean()),
                        "occupancy_shape": list(field.occupancy.shape), "step": default_step(field)},
              "reps": args.reps,
              "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                          "mitsuba": mi.__version__, "variant": mi.variant()},
              "frames": [], "normals": [], "step_sweep": []}

    for size in (128, 256):
        cam = Camera(look_at((0.3, 2.0, 4.0)), size, size, np.radians(45))
        base = None
        rows = []
        for skip in (False, True):
            for subset in SUBSETS:
                field.lookups.clear()
                ms, out = _time(lambda: render_aovs(field, cam, aovs=subset, skip_empty=skip), args.reps)
                lookups = {k: v // (args.reps + 1) for k, v in field.lookups.items()}
                row = {"size": size, "aovs": list(subset), "skip_empty": skip, "ms": ms,
                       "lookups_per_step": lookups}
                if subset == AOVS and not skip:
                    base = ms
                rows.append(row)
                print(f"{size}² skip={skip!s:5} {','.join(subset):40s} {ms:8.1f} ms  {lookups}")
        for row in rows:
            row["ratio_vs_all_no_skip"] = row["ms"] / base
        result["frames"].extend(rows)

        for mode in ("gradient", "cubic"):
            ms, out = _time(lambda: render_aovs(field, cam, aovs="depth,normal", normals=mode), args.reps)
            row = {"size": size, "normals": mode, "ms": ms, **_errors(out, cam)}
            result["normals"].append(row)
            print(f"{size}² normals={mode:8s} {ms:8.1f} ms  err {row['normal_err_deg_mean']:.2f}° mean")

    # work per ray, independent of machine load: loop iterations and σ reads
    cam = Camera(look_at((0.3, 2.0, 4.0)), 256, 256, np.radians(45))
    o, d, _ = camera_rays(cam)
    _, _, hit = field.ray_box(o, d)
    hit = hit.numpy()
    work = {}
    for skip in (False, True):
        raw = march(field, o, d, "depth", skip_empty=skip, count=True)
        it, sa = raw["iterations"].numpy()[hit], raw["samples"].numpy()[hit]
        work["skip" if skip else "no_skip"] = {"iterations_per_ray": float(it.mean()),
                                               "sigma_reads_per_ray": float(sa.mean()),
                                               "max_iterations": float(it.max())}
    work["iteration_ratio"] = work["skip"]["iterations_per_ray"] / work["no_skip"]["iterations_per_ray"]
    result["work_256_depth"] = work
    print(f"256² depth: iterations/ray {work['no_skip']['iterations_per_ray']:.1f} → "
          f"{work['skip']['iterations_per_ray']:.1f} with skipping "
          f"(σ reads {work['no_skip']['sigma_reads_per_ray']:.1f} → {work['skip']['sigma_reads_per_ray']:.1f})")

    # the plugin through mi.render (same march kernel, Mitsuba's sensor and film around it)
    import tempfile

    from npr_mi.field.io import save_field

    with tempfile.TemporaryDirectory() as tmp:
        path = save_field(field, Path(tmp) / "fit.npz")
        cam = Camera(look_at((0.3, 2.0, 4.0)), 256, 256, np.radians(45))
        scene = mi.load_dict({"type": "scene", "sensor": cam.sensor_dict(spp=1),
                              "integrator": {"type": "field_aov", "field": str(path)}})
        ms_plugin, _ = _time(lambda: mi.render(scene, spp=1).numpy(), args.reps)
        ms_direct, _ = _time(lambda: render_aovs(field, cam), args.reps)
    result["plugin"] = {"size": 256, "aovs": list(AOVS), "ms_mi_render": ms_plugin,
                        "ms_render_aovs": ms_direct, "ratio": ms_plugin / ms_direct}
    print(f"256² plugin mi.render {ms_plugin:.1f} ms vs render_aovs {ms_direct:.1f} ms")

    cam = Camera(look_at((0.3, 2.0, 4.0)), 128, 128, np.radians(45))
    vox = float(np.min(field.voxel_size))
    for k in (0.25, 0.5, 1.0, 2.0):
        ms, out = _time(lambda: render_aovs(field, cam, aovs="depth,normal,opacity", step=k * vox), args.reps)
        row = {"size": 128, "step_voxels": k, "ms": ms, **_errors(out, cam)}
        result["step_sweep"].append(row)
        print(f"step {k:4.2f} vox {ms:8.1f} ms  depth {row['depth_rel_err_median']:.4f}  "
              f"normal {row['normal_err_deg_mean']:.2f}°")

    out_dir = ROOT / "benchmarks" / "results"
    with atomic_path(out_dir / "field_aov.json") as tmp:
        tmp.write_text(json.dumps(result, indent=2))
    _plot(result, out_dir / "field_aov.png")
    print(f"wrote {out_dir / 'field_aov.json'}")


def _plot(result, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    rows = [r for r in result["frames"] if r["size"] == 256]
    labels = sorted({",".join(r["aovs"]) for r in rows}, key=lambda s: len(s))
    x = np.arange(len(labels))
    for i, skip in enumerate((False, True)):
        ms = [next(r["ms"] for r in rows if ",".join(r["aovs"]) == lab and r["skip_empty"] == skip)
              for lab in labels]
        a.bar(x + 0.4 * i, ms, 0.4, label=f"skip_empty={skip}")
    a.set_xticks(x + 0.2, [lab.replace("albedo,depth,normal,roughness,opacity", "all") for lab in labels],
                 rotation=30, ha="right")
    a.set_ylabel("ms per 256² frame")
    a.legend()
    sw = result["step_sweep"]
    b.plot([r["ms"] for r in sw], [100 * r["depth_rel_err_median"] for r in sw], "o-", label="depth err (%)")
    b.plot([r["ms"] for r in sw], [r["normal_err_deg_mean"] for r in sw], "s-", label="normal err (°)")
    for r in sw:
        b.annotate(f"{r['step_voxels']} vox", (r["ms"], r["normal_err_deg_mean"]))
    b.set_xlabel("ms per 128² frame (depth, normal, opacity)")
    b.set_ylabel("error")
    b.legend()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
