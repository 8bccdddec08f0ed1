"""Known against hidden lights: the same dataset fitted with its lights.json and with the lights
hidden (the SH environment and sun estimated jointly with the field), per scene.

For every scene, a dataset folder ``DATA_DIR/<scene>`` (48 views 256², 16 test views, made by
``npr-mi dataset``) is fitted twice with one preset:

* ``known``  — the dataset's lights;
* ``hidden`` — ``fit(..., hide_lights=True)``: lights.json ignored.

Each fit is evaluated on the test views re-shaded with the dataset's lights
(``lights="dataset"``) and with the field's own lights (``lights="fitted"``: for the hidden
fit the lights it estimated; a dataset whose lights the model cannot shade, such as an environment
map, gets no ``dataset`` row).  Recorded per scene and mode: test PSNR with both lights,
albedo PSNR (per-channel median scaling), normal MAE, mask IoU, fit seconds, the fitted
sun direction and its angle to the dataset's first directional light.

Writes ``benchmarks/results/lights.json`` and ``lights.png`` (bars per scene: known vs hidden).

Usage::

    python benchmarks/lights.py [--scenes spot cow] [--preset default] [--data-dir out/data]
        [--out-dir out/bench_lights] [--eval-views N] [--iterations N,N,N] [--modes known hidden]
        [--reuse] [--config CONFIG.json --results OTHER.json --out-dir OTHER]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import npr_mi  # noqa: E402,F401
from npr_mi.eval import evaluate  # noqa: E402
from npr_mi.field.io import load_field  # noqa: E402
from npr_mi.fit import fit  # noqa: E402
from npr_mi.fit.config import PRESETS, FitConfig, preset as make_preset  # noqa: E402
from npr_mi.utils import atomic_path  # noqa: E402

KEYS = ("psnr", "psnr_fg", "albedo_psnr", "normal_mae_deg", "mask_iou")
MODES = ("known", "hidden")


def _sun_error(field, lights_file: Path) -> tuple:
    """Degrees between the fitted sun and the dataset's first directional or point light as seen
    from the box's centre, and for a point light the ratio of the fitted light's distance from
    that centre to the true one's (None for a fitted sun at infinity); None where either is missing."""
    meta = field.meta
    if "sun_dir" not in meta or not lights_file.is_file():
        return None, None
    c = 0.5 * (np.asarray(field.bbox_min, np.float64) + np.asarray(field.bbox_max, np.float64))
    s = np.asarray(meta["sun_dir"], np.float64)
    for L in json.loads(lights_file.read_text()):
        if not isinstance(L, dict) or L.get("type") not in ("directional", "point"):
            continue
        if L["type"] == "directional":
            toward, ratio = -np.asarray(L["direction"], np.float64), None
        else:
            toward = np.asarray(L["position"], np.float64) - c
            fitted = meta.get("sun_light") or {}
            ratio = (float(np.linalg.norm(np.asarray(fitted["position"]) - c) / np.linalg.norm(toward))
                     if fitted.get("type") == "point" else None)
        cos = float(toward @ s / (np.linalg.norm(toward) * np.linalg.norm(s) + 1e-30))
        return math.degrees(math.acos(max(-1.0, min(1.0, cos)))), ratio
    return None, None


def run_scene(scene: str, args) -> dict:
    from benchmarks._report import scene_dirs

    ds, out = scene_dirs("lights.py", args.data_dir, scene, args.out_dir)
    cfg = make_preset(args.preset)
    if args.config is not None:
        cfg = FitConfig.from_dict(json.loads(Path(args.config).read_text()), base=cfg)
    if args.iterations is not None:
        cfg = cfg.replace(iterations=args.iterations)
    rows = {}
    for mode in args.modes:
        path = out / f"{scene}_{mode}_{args.preset}.npz"
        t0 = time.perf_counter()
        wall = None  # a reused field: its fit_seconds only
        if not (args.reuse and path.is_file()):
            print(f"fit {scene} ({mode} lights, {args.preset}) ...", flush=True)
            fit(ds, path, config=cfg, hide_lights=mode == "hidden")
            wall = time.perf_counter() - t0
        field = load_field(path)
        row = {"fit_seconds": field.meta.get("fit_seconds"), "fit_wall_seconds": wall}
        for lights in ("dataset", "fitted"):
            try:
                rep = evaluate(field, ds, max_views=args.eval_views, lights=lights)
            except ValueError as e:  # lights the model cannot shade (an environment map): no such row
                if lights != "dataset":
                    raise
                print(f"  {scene} {mode}: not re-shaded with the dataset's lights ({e})", flush=True)
                row[lights] = None
                continue
            row[lights] = {k: rep[k] for k in KEYS}
        row["sun_dir"] = field.meta.get("sun_dir")
        row["sun_E"] = field.meta.get("sun_E")
        row["sun_near"] = field.meta.get("sun_near")
        row["sun_light"] = field.meta.get("sun_light")
        row["sun_angle_deg"], row["sun_distance_ratio"] = _sun_error(field, ds / "lights.json")
        rows[mode] = row
        f = row["fitted"]
        d = row["dataset"] or {**f, "psnr": float("nan")}  # albedo, normals and IoU do not depend on the lights
        print(f"  {scene:10s} {mode:6s} psnr(dataset) {d['psnr']:.2f}  psnr(fitted) {f['psnr']:.2f}  "
              f"albedo {d['albedo_psnr']:.2f}  normals {d['normal_mae_deg']:.2f}°  IoU {d['mask_iou']:.4f}  "
              f"fit {row['fit_seconds']:.0f} s", flush=True)
    return rows


def plot(results: dict, path: Path) -> None:
    from benchmarks._report import bar_panels

    panels = [("psnr (dataset lights)", ("dataset", "psnr")), ("psnr (fitted lights)", ("fitted", "psnr")),
              ("albedo psnr", ("dataset", "albedo_psnr")), ("normal MAE (°)", ("dataset", "normal_mae_deg")),
              ("mask IoU", ("dataset", "mask_iou"))]

    def value(s, mode, key):
        lights, k = key
        return ((results["scenes"][s].get(mode) or {}).get(lights) or {}).get(k)

    bar_panels(path, list(results["scenes"]), MODES, panels, value,
               f"known vs hidden lights ({results['preset']} preset)", ylims={("dataset", "mask_iou"): (0.9, 1.0)},
               panel_width=4.0)


def _iterations(s: str) -> tuple:
    try:
        v = tuple(int(x) for x in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N,N,... got {s!r}") from None
    if not v or min(v) < 0:
        raise argparse.ArgumentTypeError(f"expected non-negative counts, got {s!r}")
    return v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["spot", "cow"], help="dataset folder names under --data-dir")
    ap.add_argument("--preset", default="default", choices=PRESETS)
    ap.add_argument("--iterations", type=_iterations, default=None, help="override the preset's iterations")
    ap.add_argument("--config", default=None, metavar="CONFIG.json",
                    help="JSON object of FitConfig fields overriding the preset's (as `npr-mi fit --config`); "
                         "give --results and --out-dir of their own")
    ap.add_argument("--data-dir", default=str(ROOT / "out" / "data"), help="folder of the datasets (default %(default)s)")
    ap.add_argument("--out-dir", default=str(ROOT / "out" / "bench_lights"), help="fitted fields go here")
    ap.add_argument("--eval-views", type=int, default=None, help="evaluate on the first N test views (default all)")
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES,
                    help="which fits to run (default both); rows of other runs with the same settings are kept")
    ap.add_argument("--reuse", action="store_true", help="reuse fitted fields found in --out-dir")
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "lights.json"))
    args = ap.parse_args(argv)
    res_path = Path(args.results)
    settings = {"preset": args.preset, "iterations": list(args.iterations) if args.iterations else None,
                "eval_views": args.eval_views,
                "config": json.loads(Path(args.config).read_text()) if args.config else None}
    results = {**settings, "scenes": {}}
    for scene in args.scenes:
        row = run_scene(scene, args)
        # keep the scenes of other runs with the same settings (read just before writing, so that
        # runs of different scenes side by side do not drop each other's rows)
        if res_path.is_file():
            old = json.loads(res_path.read_text())
            if {k: old.get(k) for k in settings} == settings:
                results["scenes"] = {**old.get("scenes", {}), **results["scenes"]}
        results["scenes"][scene] = {**results["scenes"].get(scene, {}), **row}
        with atomic_path(res_path, suffix=".json") as tmp:
            Path(tmp).write_text(json.dumps(results, indent=2) + "\n")
    plot(results, res_path.with_suffix(".png"))
    print(f"wrote {res_path} and {res_path.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
