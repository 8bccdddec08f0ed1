"""How long a change in the viewer's panel takes to become a frame (``npr-mi view``), at 256².

The viewer's own path runs in this process, without a browser: a :class:`npr_mi.viewer.server.Viewer`
(its viser server listening on a free port), a control changed on the server side, then what a
browser's render thread does for it — read the controls into typed settings, draw the frame
through :class:`npr_mi.frame.FrameRenderer`, encode it to 8 bits and to the PNG (full frame) or
JPEG (moving frame) viser sends.  Cases, each ``--reps`` times after a warm-up:

``param``  Gooch ``b`` changed (alternating values), full frame;
``style``  the style switched between Gooch and toon, full frame;
``lines``  Gooch ``b`` changed with Sobel silhouettes on;
``moving`` the low-resolution frame drawn while the camera moves (a new camera each time).

Also recorded: the JIT kernels the warm parameter and style changes compiled (expected: none).
Wall times depend on the load of the machine (its load average is recorded); CPU (process)
time says what the change costs.  The target is 100 ms per change on 2 cores.

Usage::

    python benchmarks/viewer_latency.py [--fit FIT.npz] [--res 256] [--reps 10]

Without ``--fit`` a voxelised sphere-on-box field (64³) is used.  Writes
``benchmarks/results/viewer_latency.json`` and ``viewer_latency.md``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import npr_mi  # noqa: E402,F401  (selects the variant)
import drjit as dr  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def _default_field(path: Path):
    from npr_mi.field.io import save_field
    from npr_mi.field.voxelize import field_from_sdf

    def sdf(p):
        s = np.linalg.norm(p - np.array([0.0, 0.15, 0.0]), axis=-1) - 0.45
        q = np.abs(p - np.array([0.0, -0.35, 0.0])) - np.array([0.55, 0.2, 0.4])
        b = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
        return np.minimum(s, b)

    save_field(field_from_sdf(sdf, res=64, sigma_max=100.0, albedo=(0.8, 0.5, 0.3)), path)
    return path


def _compiled(fn) -> int:
    """How many JIT kernels ``fn()`` compiled (launched without a hit in Dr.Jit's kernel cache)."""
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        fn()
        return sum(1 for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit"))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


def measure(fit, res: int, reps: int) -> dict:
    from viser._scene_api import _encode_image_binary

    from npr_mi.data.cameras import Camera, look_at
    from npr_mi.frame import srgb_encoded
    from npr_mi.images import to_uint8
    from npr_mi.viewer.server import MOVING_DIVISOR, Viewer

    viewer = Viewer(fit, port=0, max_res=res, out=tempfile.mkdtemp())
    c = viewer.controls
    centre = viewer._centre()
    half = 0.5 * float(np.max(np.asarray(viewer.field.bbox_max) - np.asarray(viewer.field.bbox_min)))

    def camera(k, size):
        a = 0.3 * k
        o = centre + 4.5 * half * np.array([np.sin(a), 0.35, np.cos(a)])
        return Camera(look_at(o, centre), size, size, np.radians(45))

    def frame(cam, fmt):
        s = c.settings()
        img = viewer.render(cam, s)
        u8 = to_uint8(img, srgb=srgb_encoded(s.style))
        _encode_image_binary(u8, fmt, jpeg_quality=80)

    gooch_b = c.style_handles["gooch"]["b"]
    cases = {}

    def run(name, change, moving=False):
        size = max(8, res // MOVING_DIVISOR) if moving else res
        change(-1)
        frame(camera(-1, size), "jpeg" if moving else "png")   # warm-up (compiles)
        wall, cpu = [], []
        for k in range(reps):
            t0, p0 = time.perf_counter(), time.process_time()
            change(k)
            frame(camera(k if moving else 0, size), "jpeg" if moving else "png")
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - p0)
        cases[name] = {"size": size, "wall_ms_median": 1e3 * float(np.median(wall)),
                       "wall_ms_min": 1e3 * float(np.min(wall)), "cpu_ms_median": 1e3 * float(np.median(cpu))}

    def set_b(k):
        gooch_b.value = 0.4 + 0.05 * (k % 8)

    def set_style(k):
        c.style.value = "toon" if k % 2 else "gooch"

    c.style.value = "gooch"
    run("param", set_b)
    run("style", set_style)
    c.style.value = "gooch"
    c.edges.value = "sobel"
    run("lines", set_b)
    c.edges.value = "none"
    run("moving", set_b, moving=True)

    cam = camera(0, res)
    compiled = {name: _compiled(lambda: (change(), frame(cam, "png")))
                for name, change in (("param", lambda: set_b(5)), ("style", lambda: set_style(1)),
                                     ("style_back", lambda: set_style(0)))}
    viewer.stop()
    return {"fit": str(fit), "res": res, "reps": reps, "threads": dr.thread_count(),
            "load_average": list(os.getloadavg()), "cases": cases, "kernels_compiled_on_change": compiled,
            "target_ms": 100.0}


def _print(r):
    print(f"viewer latency at {r['res']}² ({r['reps']} reps, {r['threads']} threads, "
          f"load average {r['load_average'][0]:.1f}); fit {r['fit']}\n")
    print("| change | frame | wall median (ms) | wall min (ms) | CPU median (ms) |")
    print("|---|---|---|---|---|")
    for k, v in r["cases"].items():
        print(f"| {k} | {v['size']}² | {v['wall_ms_median']:.0f} | {v['wall_ms_min']:.0f} | {v['cpu_ms_median']:.0f} |")
    print(f"\nkernels compiled by a warm change: {r['kernels_compiled_on_change']} (target: none); "
          f"target {r['target_ms']:.0f} ms per change")


def main(argv=None):
    from _report import print_and_save

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fit", default=None, help="a field file (default: a voxelised 64³ sphere on a box)")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--reps", type=int, default=10)
    a = ap.parse_args(argv)
    fit = Path(a.fit) if a.fit else _default_field(Path(tempfile.mkdtemp()) / "field.npz")
    r = measure(fit, a.res, a.reps)
    RESULTS.mkdir(parents=True, exist_ok=True)
    from npr_mi.utils import write_json

    write_json(RESULTS / "viewer_latency.json", r)
    print_and_save(_print, r, RESULTS / "viewer_latency.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
