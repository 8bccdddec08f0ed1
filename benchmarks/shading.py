"""Speed of the NPR styles: ms per frame at 256² and 512², cold and warm, field path and mesh path.

Measures, for every style (blinn_phong, specular, gooch, toon) and resolution:

* ``field``: :func:`npr_mi.shading.shade_aovs` on AOVs of an analytic sphere (the
  shading step of the field path; the AOVs are given, so this times shading
  alone, numpy conversion included).
  - ``cold_ms``: the first call in a fresh process whose Dr.Jit kernel cache
    (``$HOME/.drjit``) is empty, so it includes tracing and LLVM compilation;
  - ``warm_ms``: median of the following calls on the same view (its rays are
    cached, as when one view is shaded in several styles);
  - ``warm_new_view_ms``: median over calls on new views (rays recomputed);
  - ``recompiles_on_new_params``: kernels compiled when only parameter values,
    the light's position and the background change (must be 0: the values are
    opaque kernel inputs);
* ``mesh``: the ``npr`` integrator on Mitsuba's sphere with the style's BSDF,
  1 spp (``mi.render``), cold (fresh cache) and warm;
* ``baseline``: the same shading written in plain numpy (float64) in this
  process (on the same AOVs); ``speedup = baseline / warm`` of the field path.

Writes ``benchmarks/results/shading.json`` and ``shading.png``.

Usage: ``python benchmarks/shading.py [--res 256 512] [--repeats 5]``
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results"
STYLES = ("blinn_phong", "specular", "gooch", "toon")
PLUGIN = {"blinn_phong": "blinn_phong", "specular": "specular_only", "gooch": "gooch", "toon": "toon"}
LIGHT = "point:2,3,4"


def _camera(res):
    from npr_mi.data.cameras import Camera, look_at

    return Camera(look_at((0.6, 1.0, 4.2)), res, res, np.radians(45))


def _params(style, variant):
    """Two parameter sets per style (the second only changes values)."""
    from npr_mi.shading import formulas as F

    sets = {
        "blinn_phong": (F.BlinnPhongParams(), F.BlinnPhongParams(ambient=0.3, specular=0.2, shininess=900.0)),
        "specular": (F.SpecularParams(), F.SpecularParams(specular=0.5, shininess=4.0)),
        "gooch": (F.GoochParams(specular=0.3), F.GOOCH_PAPER),
        "toon": (F.ToonParams(rim=0.3, specular=0.5), F.ToonParams(thresholds=(0.1,), levels=(0.3, 0.9),
                                                                  rim=0.7, rim_power=2.0, specular=0.2)),
    }
    return sets[style][variant]


def worker(style: str, res: int, repeats: int) -> dict:
    """Run in a fresh process (empty kernel cache): cold and warm times of one style at one size."""
    import drjit as dr
    import mitsuba as mi

    import npr_mi  # noqa: F401
    from npr_mi.shading import analytic_sphere_aovs, shade_aovs

    cam = _camera(res)
    aovs = analytic_sphere_aovs(cam, radius=1.0, albedo=(0.8, 0.4, 0.2), roughness=0.3)
    out = {"style": style, "res": res}
    # field path
    t = time.perf_counter()
    shade_aovs(aovs, _params(style, 0), LIGHT, cam)
    out["field_cold_ms"] = 1e3 * (time.perf_counter() - t)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        shade_aovs(aovs, _params(style, 0), LIGHT, cam)
        times.append(1e3 * (time.perf_counter() - t))
    out["field_warm_ms"] = float(np.median(times))
    out["field_warm_min_ms"] = float(np.min(times))
    # a new view every call (kernel warm, rays of the new camera computed)
    from npr_mi.data.cameras import Camera, look_at

    times = []
    for i in range(repeats):
        ang = 0.1 * (i + 1)
        cam_i = Camera(look_at((4.2 * np.sin(ang), 1.0, 4.2 * np.cos(ang))), res, res, np.radians(45))
        aovs_i = analytic_sphere_aovs(cam_i, radius=1.0, albedo=(0.8, 0.4, 0.2), roughness=0.3)
        t = time.perf_counter()
        shade_aovs(aovs_i, _params(style, 0), LIGHT, cam_i)
        times.append(1e3 * (time.perf_counter() - t))
    out["field_warm_new_view_ms"] = float(np.median(times))
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()
    shade_aovs(aovs, _params(style, 1), "point:-3,1,2", cam, background=(0.2, 0.3, 0.4))
    hist = dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    out["recompiles_on_new_params"] = sum(1 for k in hist if k.get("type") == dr.KernelType.JIT
                                          and not k.get("cache_hit", True))
    out["kernels_per_frame"] = sum(1 for k in hist if k.get("type") == dr.KernelType.JIT)
    # mesh path
    sensor = cam.sensor_dict(spp=1, sampler="stratified")
    sensor["sampler"]["jitter"] = False
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "npr", "light": LIGHT}, "sensor": sensor,
                          "s": {"type": "sphere", "bsdf": {"type": PLUGIN[style]}}})
    t = time.perf_counter()
    img = mi.render(scene)
    dr.eval(img)
    np.asarray(img)
    out["mesh_cold_ms"] = 1e3 * (time.perf_counter() - t)
    times = []
    for i in range(repeats):
        t = time.perf_counter()
        img = mi.render(scene, seed=i + 1)
        np.asarray(img)
        times.append(1e3 * (time.perf_counter() - t))
    out["mesh_warm_ms"] = float(np.median(times))
    return out


def numpy_baseline(style: str, aovs: dict, cam) -> np.ndarray:
    """The same shading in float64 numpy (the reference the tests use), composited over white."""
    p = _params(style, 0)
    o, d = cam.rays()
    n = aovs["normal"].astype(np.float64)
    pos = o + aovs["depth"][..., None] * d
    lp = np.array([float(x) for x in LIGHT.split(":")[1].split(",")])
    l = lp - pos
    l /= np.maximum(np.linalg.norm(l, axis=-1, keepdims=True), 1e-12)
    v = -d
    h = l + v
    h /= np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-12)
    ndl = np.clip(np.sum(n * l, -1), -1, 1)
    ndh = np.clip(np.sum(n * h, -1), 0, 1)
    kd = aovs["albedo"].astype(np.float64)
    rough = aovs["roughness"]
    if style in ("blinn_phong", "specular"):
        spec = p.specular * ndh ** p.shininess * (1 - rough)
        c = spec[..., None] + (kd * (p.ambient + np.maximum(ndl, 0))[..., None] if style == "blinn_phong" else 0)
    elif style == "gooch":
        t = (1 + ndl)[..., None] / 2
        c = t * (np.array([p.y, p.y, 0]) + p.beta * kd) + (1 - t) * (np.array([0, 0, p.b]) + p.alpha * kd)
        c = c + (p.specular * ndh ** p.shininess * (1 - rough))[..., None]
    else:
        idx = np.searchsorted(np.array(p.thresholds), ndl, side="right")
        c = kd * np.array(p.levels)[idx][..., None]
        c = c + (p.rim * np.clip(1 - np.sum(n * v, -1), 0, 1) ** p.rim_power)[..., None]
        c = c + np.where((1 - rough) * ndh ** p.shininess >= p.spot_threshold, p.specular, 0.0)[..., None]
    a = aovs["opacity"][..., None]
    return (a * c + (1 - a)).astype(np.float32)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, nargs="+", default=[256, 512])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--worker", nargs=2, metavar=("STYLE", "RES"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.worker[0], int(args.worker[1]), args.repeats)))
        return 0

    rows = []
    for res in args.res:
        for style in STYLES:
            with tempfile.TemporaryDirectory() as home:
                env = dict(os.environ, HOME=home, NPR_MI_QUIET="1")
                r = subprocess.run([sys.executable, __file__, "--worker", style, str(res),
                                    "--repeats", str(args.repeats)],
                                   env=env, capture_output=True, text=True, check=True)
            row = json.loads(r.stdout.strip().splitlines()[-1])
            rows.append(row)

    # numpy baseline, in this process, and the agreement of the two
    import npr_mi  # noqa: F401
    from npr_mi.shading import analytic_sphere_aovs, shade_aovs

    for row in rows:
        cam = _camera(row["res"])
        aovs = analytic_sphere_aovs(cam, radius=1.0, albedo=(0.8, 0.4, 0.2), roughness=0.3)
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            ref = numpy_baseline(row["style"], aovs, cam)
            times.append(1e3 * (time.perf_counter() - t))
        row["numpy_baseline_ms"] = float(np.median(times))
        row["speedup_vs_numpy"] = row["numpy_baseline_ms"] / row["field_warm_ms"]
        img = shade_aovs(aovs, _params(row["style"], 0), LIGHT, cam)
        diff = np.abs(img - ref)
        if row["style"] == "toon":  # hard edges may flip where rounding straddles a threshold
            row["max_abs_diff_vs_numpy"] = float(np.quantile(diff, 0.999))
        else:
            row["max_abs_diff_vs_numpy"] = float(diff.max())

    result = {
        "benchmark": "shading",
        "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine(),
                    "cpus": os.cpu_count()},
        "variant": __import__("mitsuba").variant(),
        "light": LIGHT,
        "repeats": args.repeats,
        "rows": rows,
    }
    from npr_mi.utils import atomic_path

    OUT.mkdir(parents=True, exist_ok=True)
    with atomic_path(OUT / "shading.json") as tmp:
        tmp.write_text(json.dumps(result, indent=2) + "\n")

    print(f"{'style':>12} {'res':>5} {'field cold':>11} {'field warm':>11} {'new view':>9} {'mesh cold':>10} {'mesh warm':>10} "
          f"{'numpy':>8} {'speedup':>8} {'recompiles':>10}")
    for r in rows:
        print(f"{r['style']:>12} {r['res']:>5} {r['field_cold_ms']:>9.1f}ms {r['field_warm_ms']:>9.2f}ms "
              f"{r['field_warm_new_view_ms']:>7.2f}ms "
              f"{r['mesh_cold_ms']:>8.1f}ms {r['mesh_warm_ms']:>8.2f}ms {r['numpy_baseline_ms']:>6.1f}ms "
              f"{r['speedup_vs_numpy']:>7.2f}x {r['recompiles_on_new_params']:>10d}")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(args.res), figsize=(5 * len(args.res), 3.6), squeeze=False)
    for ax, res in zip(axes[0], args.res):
        rr = [r for r in rows if r["res"] == res]
        x = np.arange(len(rr))
        series = (("field_warm_ms", "field warm"), ("field_warm_new_view_ms", "field, new view"),
                  ("mesh_warm_ms", "mesh warm"), ("numpy_baseline_ms", "numpy baseline"))
        for k, (key, label) in enumerate(series):
            ax.bar(x + (k - 1.5) * 0.2, [r[key] for r in rr], 0.2, label=label)
        ax.set_xticks(x, [r["style"] for r in rr])
        ax.set_ylabel("ms per frame")
        ax.set_title(f"{res}² (cold field: {np.mean([r['field_cold_ms'] for r in rr]):.0f} ms)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(OUT / "shading.png") as tmp:
        fig.savefig(tmp, dpi=110)
    print(f"wrote {OUT / 'shading.json'} and {OUT / 'shading.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
