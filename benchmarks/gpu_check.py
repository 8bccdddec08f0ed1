"""The GPU path: device check, the NPR frame timing and the summary JSON of ``benchmarks/gpu_check.sh``.

Sub-commands (the shell script calls them in order)::

    python benchmarks/gpu_check.py device [--variant cuda_ad_rgb]
        exit 0 when the variant starts (prints the device), else one line
        ``gpu_check: error: ...`` on stderr and exit 3
    python benchmarks/gpu_check.py frame FIT.npz DATASET --json OUT.json [--res 256 512] [--reps 5]
        the NPR frame — Gooch shading of the field's AOVs, scan silhouettes (opacity mode) and
        Sobel creases as strokes, composited — timed per part (median of warm repetitions),
        with the count of kernels compiled by a second frame with another light and camera
        (a parameter change should compile nothing)
    python benchmarks/gpu_check.py summary --out OUT.json --fit-seconds S --eval EVAL.json
        --frame FRAME.json [--cpu-eval benchmarks/results/fit_spot_default_eval.json]

The variant is the one ``npr_mi`` selects (``$NPR_MI_VARIANT``; the script sets ``cuda_ad_rgb``).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _fail(msg: str, code: int = 3) -> int:
    print(f"gpu_check: error: {msg}", file=sys.stderr, flush=True)
    return code


def _write_json(path, obj):
    from npr_mi.utils import atomic_path

    with atomic_path(Path(path), suffix=".json") as tmp:
        Path(tmp).write_text(json.dumps(obj, indent=1, default=float))


def cmd_device(args) -> int:
    import npr_mi

    try:
        npr_mi.set_variant(args.variant)
    except ValueError as e:
        return _fail(f"no usable CUDA device for {args.variant}: {e}")
    import drjit as dr
    import mitsuba as mi

    try:  # a first kernel: a driver that loads but cannot launch fails here
        x = dr.arange(mi.Float, 1024)
        s = float(dr.sum(x * x)[0])
    except Exception as e:  # noqa: BLE001 - any launch failure means no usable device
        return _fail(f"{args.variant} selected but a kernel launch failed: {str(e).splitlines()[0]}")
    name = "unknown"
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=30)
        if out.returncode == 0 and out.stdout.strip():
            name = out.stdout.strip().splitlines()[0]
    except (OSError, subprocess.TimeoutExpired):
        pass
    print(f"{mi.variant()} on {name} (test kernel sum {s:.0f})")
    return 0


def _frame(field, cam, light):
    """One NPR frame: parts timed (seconds) and the composited image."""
    import drjit as dr

    from npr_mi.edges import compose_gooch, normal_edges, scan, strokes
    from npr_mi.field.march import render_aovs
    from npr_mi.shading.field import needed_aovs, shade_aovs

    t = {}
    t0 = time.perf_counter()
    names = tuple(dict.fromkeys(needed_aovs("gooch", light) + ("depth", "opacity", "normal")))
    aovs = render_aovs(field, cam, aovs=names)
    t1 = time.perf_counter()
    rgb = shade_aovs(aovs, "gooch", light, cam)
    t2 = time.perf_counter()
    sil = scan(field, cam, mode="opacity")
    _ = sil.silhouette.sum()
    dr.sync_thread()
    t3 = time.perf_counter()
    crease = normal_edges(aovs["normal"], aovs["opacity"], method="sobel")
    img = compose_gooch(rgb, strokes(sil.silhouette, sil.depth, a=2.0, b=1.0), strokes(crease, aovs["depth"]))
    t4 = time.perf_counter()
    t.update(aovs=t1 - t0, shading=t2 - t1, scan=t3 - t2, creases_compose=t4 - t3, total=t4 - t0)
    return t, img


def cmd_frame(args) -> int:
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import npr_mi
    from npr_mi.data import load_dataset
    from npr_mi.field.io import load_field
    from npr_mi.shading.lights import parse_light

    if npr_mi.variant_error is not None:
        return _fail(str(npr_mi.variant_error))
    if not Path(args.fit).exists():
        return _fail(f"fit: {args.fit} does not exist", 2)
    field = load_field(args.fit)
    cams = load_dataset(args.dataset, "test").cameras
    light_a, light_b = parse_light("dir:-0.5,-1,-0.6"), parse_light("dir:0.4,-1,-0.3")
    rows = []
    for res in args.res:
        cam = cams[0].with_resolution(res)
        cam2 = cams[min(1, len(cams) - 1)].with_resolution(res)
        _frame(field, cam, light_a)  # compiles
        times = [_frame(field, cam, light_a)[0] for _ in range(args.reps)]
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history_clear()
        _, img = _frame(field, cam2, light_b)  # another camera and light
        hist = dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        compiled = sum(1 for h in hist if h["type"] == dr.KernelType.JIT and not h.get("cache_hit", 0))
        med = {k: float(np.median([t[k] for t in times])) * 1e3 for k in times[0]}
        rows.append({"res": res, "ms": med, "kernels_compiled_on_change": compiled,
                     "finite": bool(np.all(np.isfinite(img)))})
        print(f"frame {res}²: " + ", ".join(f"{k} {v:.1f} ms" for k, v in med.items())
              + f"; kernels compiled after a light/camera change: {compiled}", flush=True)
    _write_json(args.json, {"benchmark": "npr_frame", "variant": mi.variant(), "fit": str(args.fit),
                            "style": "gooch + scan silhouettes + sobel creases", "reps": args.reps, "frames": rows})
    return 0


def cmd_summary(args) -> int:
    ev = json.loads(Path(args.eval).read_text())
    fr = json.loads(Path(args.frame).read_text())
    cpu = json.loads(Path(args.cpu_eval).read_text()) if args.cpu_eval and Path(args.cpu_eval).exists() else None
    keys = ("psnr", "albedo_psnr", "normal_mae_deg", "depth_rel_err", "mask_iou", "render_ms_per_frame", "fit_seconds")
    out = {"benchmark": "gpu_check", "variant": fr.get("variant"), "device": args.device,
           "fit_wall_seconds": args.fit_seconds, "eval": {k: ev.get(k) for k in keys},
           "frame": fr["frames"],
           "cpu_reference": {k: cpu.get(k) for k in keys} if cpu else None,
           "fit_speedup_vs_cpu_reference": (cpu["fit_seconds"] / args.fit_seconds
                                            if cpu and cpu.get("fit_seconds") and args.fit_seconds else None)}
    _write_json(args.out, out)
    print(json.dumps({k: out[k] for k in ("variant", "device", "fit_wall_seconds", "eval",
                                          "fit_speedup_vs_cpu_reference")}, indent=1, default=float))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("device", help="exit 0 when the CUDA variant starts")
    d.add_argument("--variant", default="cuda_ad_rgb")
    f = sub.add_parser("frame", help="time the NPR frame")
    f.add_argument("fit")
    f.add_argument("dataset")
    f.add_argument("--json", required=True)
    f.add_argument("--res", type=int, nargs="+", default=[256, 512])
    f.add_argument("--reps", type=int, default=5)
    s = sub.add_parser("summary", help="merge the results into one JSON")
    s.add_argument("--out", required=True)
    s.add_argument("--fit-seconds", type=float, required=True)
    s.add_argument("--eval", required=True)
    s.add_argument("--frame", required=True)
    s.add_argument("--device", default="")
    s.add_argument("--cpu-eval", default=str(ROOT / "benchmarks" / "results" / "fit_spot_default_eval.json"))
    args = p.parse_args(argv)
    if args.cmd == "frame" and (args.reps < 1 or any(r < 8 or r > 4096 for r in args.res)):
        return _fail("frame: --reps must be >= 1 and --res within 8..4096", 2)
    return {"device": cmd_device, "frame": cmd_frame, "summary": cmd_summary}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
