"""The sparse surface band against the dense grid: the same fit with and without it, per scene.

For every scene a dataset folder ``DATA_DIR/<scene>`` (48 views 256², 16 test views, made by
``npr-mi dataset``) is fitted twice in this process with one preset, known lights:

* ``dense`` — the preset with ``band_factor`` 0 (the last grid stage at 128³, as ``--preset dense``);
* ``band``  — the same with ``band_factor`` 2 (as the default): a stage that refines σ on a 256³
  lattice stored only in the bricks around the surface, whose normals the refinement shades with.

Both are evaluated on the test views (test PSNR, albedo PSNR with per-channel median scaling,
normal MAE, mask IoU, render time) and timed (fit wall seconds, stage seconds, peak RSS growth
of the process), and the band's size is recorded (bricks, share of the lattice, MB).  Ratios
band / dense are printed per scene.  Scenes in ``--held-out`` are reported apart: the band's
settings were chosen on the others.

Writes ``benchmarks/results/band.json`` (after every scene) and ``band.png``.

Usage::

    python benchmarks/band.py [--scenes bricks spot fandisk primitives] [--held-out truss cow]
        [--data-dir out/data] [--out-dir out/bench_band] [--preset default] [--reuse]
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import npr_mi  # noqa: E402,F401
from npr_mi.eval import evaluate  # noqa: E402
from npr_mi.field.io import load_field  # noqa: E402
from npr_mi.fit import fit  # noqa: E402
from npr_mi.fit.config import preset as make_preset  # noqa: E402
from npr_mi.utils import atomic_path  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
KEYS = ("psnr", "psnr_fg", "albedo_psnr", "normal_mae_deg", "mask_iou", "depth_rel_err",
        "render_ms_per_frame")
MODES = {"dense": {"band_factor": 0}, "band": {"band_factor": 2}}


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_scene(scene: str, args) -> dict:
    from benchmarks._report import scene_dirs

    ds, out = scene_dirs("band.py", args.data_dir, scene, args.out_dir)
    rows = {}
    for mode, over in MODES.items():
        cfg = make_preset(args.preset, **over)
        path = out / f"{scene}_{mode}_{args.preset}.npz"
        wall, rss0 = None, _rss_mb()
        if not (args.reuse and path.is_file()):
            print(f"fit {scene} ({mode}, {args.preset}) ...", flush=True)
            t0 = time.perf_counter()
            fit(ds, path, config=cfg)
            wall = time.perf_counter() - t0
        field = load_field(path)
        rep = evaluate(field, ds)
        rows[mode] = {**{k: rep[k] for k in KEYS}, "fit_seconds": field.meta.get("fit_seconds"),
                      "fit_wall_seconds": wall, "peak_rss_mb": _rss_mb(), "rss_growth_mb": _rss_mb() - rss0,
                      "stages": [{k: s[k] for k in ("kind", "resolution", "iterations", "seconds", "psnr")}
                                 for s in field.meta.get("fit_stats", [])],
                      "band": field.meta.get("band")}
        r = rows[mode]
        print(f"  {scene:10s} {mode:5s} psnr {r['psnr']:.2f}  albedo {r['albedo_psnr']:.2f}  "
              f"normals {r['normal_mae_deg']:.2f}°  IoU {r['mask_iou']:.4f}  fit {r['fit_seconds']:.0f} s  "
              f"render {r['render_ms_per_frame']:.0f} ms", flush=True)
    d, b = rows["dense"], rows["band"]
    rows["ratios"] = {"fit_seconds": b["fit_seconds"] / d["fit_seconds"],
                      "render_ms": b["render_ms_per_frame"] / d["render_ms_per_frame"]}
    rows["delta"] = {k: b[k] - d[k] for k in ("psnr", "albedo_psnr", "normal_mae_deg", "mask_iou")}
    print(f"  {scene:10s} band − dense: psnr {rows['delta']['psnr']:+.2f} dB, albedo "
          f"{rows['delta']['albedo_psnr']:+.2f} dB, normals {rows['delta']['normal_mae_deg']:+.2f}°; "
          f"fit × {rows['ratios']['fit_seconds']:.2f}, render × {rows['ratios']['render_ms']:.2f}", flush=True)
    return rows


def plot(results: dict, path: Path) -> None:
    from benchmarks._report import bar_panels

    scenes = list(results["scenes"])
    held = set(results["held_out"])
    bar_panels(path, scenes, MODES,
               [("normal MAE (°)", "normal_mae_deg"), ("albedo PSNR (dB)", "albedo_psnr"),
                ("fit seconds", "fit_seconds")],
               lambda s, mode, key: results["scenes"][s][mode][key],
               "dense 128³ vs sparse band 256³ (* not tuned on)",
               tick_labels=[s + ("*" if s in held else "") for s in scenes])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["bricks", "spot", "fandisk", "primitives"])
    ap.add_argument("--held-out", nargs="*", default=["truss", "cow", "teapot", "rocker-arm"])
    ap.add_argument("--data-dir", default=str(ROOT / "out" / "data"))
    ap.add_argument("--out-dir", default=str(ROOT / "out" / "bench_band"))
    ap.add_argument("--preset", default="default")
    ap.add_argument("--reuse", action="store_true", help="evaluate existing fits in --out-dir again")
    ap.add_argument("--results", default=str(RESULTS / "band.json"))
    args = ap.parse_args(argv)
    res_path = Path(args.results)
    results = {"preset": args.preset, "modes": MODES, "held_out": list(args.held_out), "scenes": {}}
    if res_path.is_file():  # keep the scenes of an earlier run that this one does not redo
        old = json.loads(res_path.read_text())
        if old.get("preset") == args.preset:
            results["scenes"].update(old.get("scenes", {}))
    for scene in list(args.scenes) + list(args.held_out):
        results["scenes"][scene] = run_scene(scene, args)
        with atomic_path(res_path) as tmp:
            tmp.write_text(json.dumps(results, indent=1) + "\n")
    plot(results, res_path.with_suffix(".png"))
    print(f"wrote {res_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
