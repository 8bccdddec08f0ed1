"""Fits of data npr-mi did not make: plain NeRF-synthetic copies, known and hidden lights, moved scenes.

For every scene × placement × lights:

1. the dataset of the scene (``scenes/<scene>.xml``, or ``scenes/placed/<scene>_<placement>.xml``
   for the placements ``half0.5``, ``half1.5`` — bounding box half-size 0.5 / 1.5 — and
   ``offset`` — centre (0.3, -0.2, 0.25)), made or reused through
   :func:`npr_mi.pipeline.ensure_dataset`;
2. a plain copy of it (:func:`npr_mi.data.plain.plain_copy`: ``transforms_*.json`` and the RGBA
   PNGs only — no ground truth, no ``meta.json``, so the fit finds its own box); with ``known``
   lights the copy also holds the original's ``lights.json`` (and environment maps), with
   ``hidden`` lights it holds none and the fit runs with ``--hide-lights``;
3. ``npr-mi fit COPY FIT.npz --preset P`` (a subprocess, timed: ``fit_seconds``);
4. ``npr-mi eval FIT.npz DATASET`` against the original dataset's ground truth (test split);
   for hidden lights ``--light fitted`` is passed when ``npr-mi eval`` has that option, and the
   row's ``eval_lights`` says which lights re-shaded the test views.

The tuning scenes (spot, fandisk, primitives, bunny) and the held-out ones (cow, teapot,
rocker-arm) are reported separately.  Writes ``benchmarks/results/foreign.json`` (``--small``:
``foreign_small.json``) with one row per fit — ``scene``, ``set``, ``placement``, ``lights``,
``psnr``, ``albedo_psnr``, ``normal_mae_deg``, ``mask_iou``, ``depth_rel_err``, ``fit_seconds``,
``box`` (the fit's box, ``[min xyz, max xyz]``), ``true_box`` (the scene's), ``eval_lights`` —
a PNG of grouped bars (known vs hidden per scene; change of each placement against the
canonical one), and prints the table.  Fits are reused when their dataset, lights and fit
options are unchanged.

Run: ``python benchmarks/foreign.py [--scenes spot,cow] [--placements canonical,offset]
[--lights known,hidden] [--preset default] [--res 256] [--views 48] [--test-views 16]
[--spp 128] [--iterations N,N] [--small] [--out-root out/foreign] [--label NAME]``.

The JSON's ``placement_deltas`` compare every placement with the canonical one (same scene,
lights and fit options): ``d_psnr``, ``d_albedo_psnr``, ``d_normal_mae_deg``, ``d_mask_iou`` and
``within_target`` (|Δ| ≤ 0.5 dB on both PSNRs and ≤ 1° on the normals, the target of a fit
that does not depend on the scene's scale and position).  ``--label`` keeps the fits of one
version of the code apart from another's on the same datasets (``fit_<lights>_<label>``).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("NPR_MI_QUIET", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from npr_mi.data.plain import plain_copy  # noqa: E402
from npr_mi.pipeline import ensure_dataset  # noqa: E402
from npr_mi.utils import atomic_path  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
SCENES = ROOT / "scenes"
TUNING = ("spot", "fandisk", "primitives", "bunny")
HELD_OUT = ("cow", "teapot", "rocker-arm")
PLACEMENTS = ("canonical", "half0.5", "half1.5", "offset")
LIGHTS = ("known", "hidden")
METRICS = ("psnr", "albedo_psnr", "normal_mae_deg", "mask_iou", "depth_rel_err")
#: ``--small``: sizes that check the benchmark runs end to end in a few minutes.
SMALL = {"res": 48, "views": 12, "test_views": 2, "spp": 4, "preset": "fast", "iterations": "80,80"}


def scene_file(scene: str, placement: str) -> Path:
    """The XML of ``scene`` at ``placement``."""
    if placement == "canonical":
        return SCENES / f"{scene}.xml"
    return SCENES / "placed" / f"{scene}_{placement}.xml"


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "npr_mi.cli", *args]


def _eval_has_light_option() -> bool:
    import re

    r = subprocess.run(_cli("eval", "--help"), capture_output=True, text=True, cwd=ROOT)
    return re.search(r"--light(?![-\w])", r.stdout) is not None


def _run(cmd: list[str], log: Path) -> float:
    """Run ``cmd`` (output to ``log``); seconds taken.  A failure raises with the log's last lines."""
    t0 = time.perf_counter()
    with open(log, "w") as f:
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        tail = log.read_text().strip().splitlines()[-5:]
        raise RuntimeError(f"{' '.join(cmd[2:])} failed (exit {r.returncode}):\n  " + "\n  ".join(tail))
    return dt


def fit_and_eval(ds: Path, ds_key: str, work: Path, lights: str, preset: str, iterations: str | None,
                 eval_light_option: bool) -> dict:
    """Fit the plain copy of dataset ``ds`` with ``lights`` (known/hidden) and evaluate it on ``ds``."""
    work.mkdir(parents=True, exist_ok=True)
    copy, fit, report = work / "plain", work / "fit.npz", work / "eval.json"
    key = hashlib.sha256(json.dumps([ds_key, lights, preset, iterations, eval_light_option]).encode()).hexdigest()
    key_file = work / "key.json"
    if report.is_file() and fit.is_file() and key_file.is_file():
        try:
            old = json.loads(key_file.read_text())
        except ValueError:
            old = {}
        if old.get("key") == key:
            return {**json.loads(report.read_text()), "_fit_seconds_wall": old.get("fit_seconds"), "_reused": True}
    for p in (key_file, report, fit):
        if p.exists():
            p.unlink()
    if copy.exists():
        shutil.rmtree(copy)
    plain_copy(ds, copy, lights=(lights == "known"))
    cmd = ["fit", str(copy), str(fit), "--preset", preset]
    if lights == "hidden":
        cmd.append("--hide-lights")
    if iterations:
        cmd += ["--iterations", iterations]
    fit_s = _run(_cli(*cmd), work / "fit.log")
    ev = ["eval", str(fit), str(ds), "--json", str(report)]
    if lights == "hidden" and eval_light_option:
        ev += ["--light", "fitted"]
    _run(_cli(*ev), work / "eval.log")
    with atomic_path(key_file) as tmp:
        tmp.write_text(json.dumps({"key": key, "fit_seconds": fit_s}) + "\n")
    return {**json.loads(report.read_text()), "_fit_seconds_wall": fit_s, "_reused": False}


def field_box(fit: Path) -> list:
    """The box ``[min xyz, max xyz]`` of a fitted field file."""
    with np.load(fit, allow_pickle=False) as z:
        return [np.asarray(z["bbox_min"], float).round(4).tolist(), np.asarray(z["bbox_max"], float).round(4).tolist()]


def _finite(v):
    return float(v) if v is not None and np.isfinite(v) else None


def _fmt(v, spec):
    return "-" if v is None else format(v, spec)


#: Largest change against the canonical placement that counts as the same accuracy.
TARGET = {"psnr": 0.5, "albedo_psnr": 0.5, "normal_mae_deg": 1.0}


def placement_deltas(rows: list[dict]) -> list[dict]:
    """Every non-canonical row against the canonical row of the same scene and lights."""
    base = {(r["scene"], r["lights"]): r for r in rows if r["placement"] == "canonical"}
    out = []
    for r in rows:
        b = base.get((r["scene"], r["lights"]))
        if r["placement"] == "canonical" or b is None:
            continue
        d = {f"d_{m}": (None if r.get(m) is None or b.get(m) is None else r[m] - b[m])
             for m in ("psnr", "albedo_psnr", "normal_mae_deg", "mask_iou")}
        ok = all(d[f"d_{m}"] is not None and abs(d[f"d_{m}"]) <= t for m, t in TARGET.items())
        out.append({"scene": r["scene"], "placement": r["placement"], "lights": r["lights"], **d,
                    "within_target": bool(ok)})
    return out


def print_table(rows: list[dict]) -> None:
    head = (f"{'set':9} {'scene':11} {'placement':10} {'lights':7} {'psnr':>6} {'alb':>6} {'nrm°':>6} "
            f"{'iou':>6} {'depth':>6} {'fit s':>7}  box")
    print(head)
    print("-" * len(head))
    for r in rows:
        box = r["box"]
        half = max(b - a for a, b in zip(*box)) / 2
        centre = [(a + b) / 2 for a, b in zip(*box)]
        print(f"{r['set']:9} {r['scene']:11} {r['placement']:10} {r['lights']:7} {_fmt(r['psnr'], '6.2f')} "
              f"{_fmt(r['albedo_psnr'], '6.2f')} {_fmt(r['normal_mae_deg'], '6.2f')} {_fmt(r['mask_iou'], '6.3f')} "
              f"{_fmt(r['depth_rel_err'], '6.3f')} {_fmt(r['fit_seconds'], '7.1f')}  "
              f"half {half:.3f} at ({', '.join(f'{c:.2f}' for c in centre)})")


def plot(rows: list[dict], path: Path) -> None:
    """Grouped bars: known vs hidden per scene (canonical placement), and placement deltas."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    placements = [p for p in PLACEMENTS if any(r["placement"] == p for r in rows)]
    lights = [lt for lt in LIGHTS if any(r["lights"] == lt for r in rows)]
    get = {(r["scene"], r["placement"], r["lights"]): r for r in rows}
    shown = ("albedo_psnr", "normal_mae_deg", "psnr")
    base = "canonical" if "canonical" in placements else placements[0]
    others = [p for p in placements if p != base]
    nrow = 2 if others else 1
    fig, axes = plt.subplots(nrow, len(shown), figsize=(4.2 * len(shown), 3.4 * nrow), squeeze=False)
    x = np.arange(len(scenes))
    w = 0.8 / max(len(lights), 1)
    for j, m in enumerate(shown):
        ax = axes[0, j]
        for k, lt in enumerate(lights):
            vals = [(get.get((s, base, lt)) or {}).get(m) for s in scenes]
            ax.bar(x + (k - (len(lights) - 1) / 2) * w, [np.nan if v is None else v for v in vals], w, label=lt)
        ax.set_xticks(x, [s + ("*" if s in HELD_OUT else "") for s in scenes], rotation=30, fontsize=8)
        ax.set_title(f"{m} ({base})", fontsize=9)
        if j == 0:
            ax.legend(fontsize=8)
        if others:
            ax = axes[1, j]
            combos = [(p, lt) for p in others for lt in lights]
            wd = 0.8 / len(combos)
            for k, (p, lt) in enumerate(combos):
                vals = []
                for s in scenes:
                    a, b = get.get((s, base, lt)), get.get((s, p, lt))
                    ok = a and b and a.get(m) is not None and b.get(m) is not None
                    vals.append(b[m] - a[m] if ok else np.nan)
                ax.bar(x + (k - (len(combos) - 1) / 2) * wd, vals, wd, label=f"{p} {lt}")
            ax.axhline(0, color="k", lw=0.6)
            ax.set_xticks(x, [s + ("*" if s in HELD_OUT else "") for s in scenes], rotation=30, fontsize=8)
            ax.set_title(f"Δ {m} vs {base}", fontsize=9)
            if j == 0:
                ax.legend(fontsize=7)
    fig.suptitle("plain NeRF-synthetic copies: known vs hidden lights (* held out of tuning)", fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def _names(text: str, allowed, what: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in allowed]
    if not names or bad:
        raise ValueError(f"--{what}: expected names from {', '.join(allowed)}, got {text!r}")
    return names


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default=",".join(TUNING + HELD_OUT), help="comma-separated scenes")
    ap.add_argument("--placements", default=",".join(PLACEMENTS), help="canonical, half0.5, half1.5, offset")
    ap.add_argument("--lights", default=",".join(LIGHTS), help="known, hidden")
    ap.add_argument("--preset", default=None, help="fit preset (default: default; --small: fast)")
    ap.add_argument("--iterations", default=None, help="iterations per fit stage, passed to npr-mi fit")
    ap.add_argument("--res", type=int, default=None, help="image size (default 256)")
    ap.add_argument("--views", type=int, default=None, help="training views (default 48)")
    ap.add_argument("--test-views", type=int, default=None, help="test views (default 16)")
    ap.add_argument("--spp", type=int, default=None, help="samples per pixel of the datasets (default 128)")
    ap.add_argument("--small", action="store_true",
                    help=f"tiny sizes and the fast preset ({', '.join(f'{k} {v}' for k, v in SMALL.items())})")
    ap.add_argument("--out-root", default=None,
                    help="datasets and fits (default out/foreign, --small out/foreign_small)")
    ap.add_argument("--json", default=None, help="results file (default benchmarks/results/foreign[_small].json)")
    ap.add_argument("--label", default="", help="suffix of the fit folders (fit_<lights>_<label>): fits of "
                    "another version of the code on the same datasets")
    a = ap.parse_args(argv)
    try:
        scenes = _names(a.scenes, TUNING + HELD_OUT, "scenes")
        placements = _names(a.placements, PLACEMENTS, "placements")
        lights = _names(a.lights, LIGHTS, "lights")
    except ValueError as e:
        ap.error(str(e))
    if a.label and not all(ch.isalnum() or ch in "_-" for ch in a.label):
        ap.error(f"--label: expected letters, digits, '_' or '-', got {a.label!r}")
    d = SMALL if a.small else {"res": 256, "views": 48, "test_views": 16, "spp": 128, "preset": "default",
                               "iterations": None}
    res, views = a.res or d["res"], a.views or d["views"]
    test_views, spp = a.test_views or d["test_views"], a.spp or d["spp"]
    preset, iterations = a.preset or d["preset"], a.iterations or d["iterations"]
    suffix = "_small" if a.small else ""
    out_root = Path(a.out_root or ROOT / "out" / f"foreign{suffix}")
    json_path = Path(a.json) if a.json else RESULTS / f"foreign{suffix}.json"
    settings = {"views": views, "test_views": test_views, "res": res, "spp": spp}
    eval_light = _eval_has_light_option()

    rows = []
    for scene in scenes:
        for placement in placements:
            xml = scene_file(scene, placement)
            st = ensure_dataset(xml, out_root / scene / placement, settings=settings)
            meta = json.loads((st.path / "meta.json").read_text())
            for lt in lights:
                t0 = time.perf_counter()
                work = out_root / scene / placement / (f"fit_{lt}_{a.label}" if a.label else f"fit_{lt}")
                rep = fit_and_eval(st.path, st.key, work, lt, preset, iterations, eval_light)
                row = {"scene": scene, "set": "held-out" if scene in HELD_OUT else "tuning",
                       "placement": placement, "lights": lt,
                       **{m: _finite(rep.get(m)) for m in METRICS},
                       "fit_seconds": rep.get("fit_seconds") or rep.get("_fit_seconds_wall"),
                       "box": field_box(work / "fit.npz"), "true_box": meta["bbox"],
                       "eval_lights": (rep.get("settings") or {}).get("lights"),
                       "reused": rep["_reused"]}
                rows.append(row)
                print(f"[{time.perf_counter() - t0:6.1f} s] {scene} {placement} {lt}: albedo "
                      f"{_fmt(row['albedo_psnr'], '.2f')} dB, normals {_fmt(row['normal_mae_deg'], '.2f')}°, "
                      f"IoU {_fmt(row['mask_iou'], '.3f')}", flush=True)
    rows.sort(key=lambda r: (r["set"] != "tuning", r["scene"], PLACEMENTS.index(r["placement"]),
                             LIGHTS.index(r["lights"])))
    result = {
        "settings": {**settings, "preset": preset, "iterations": iterations, "small": bool(a.small),
                     "tuning_scenes": [s for s in scenes if s in TUNING],
                     "held_out_scenes": [s for s in scenes if s in HELD_OUT],
                     "placements": {"canonical": "bbox half-size 1 at the origin", "half0.5": "half-size 0.5",
                                    "half1.5": "half-size 1.5", "offset": "half-size 1 at (0.3, -0.2, 0.25)"},
                     "hidden_eval_lights": ("fitted (npr-mi eval --light fitted)" if eval_light else
                                            "the dataset's lights: npr-mi eval has no --light option, so hidden-"
                                            "light fits are re-shaded with the original lights"),
                     "label": a.label, "target": TARGET},
        "rows": rows,
        "placement_deltas": placement_deltas(rows),
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    with atomic_path(json_path) as tmp:
        tmp.write_text(json.dumps(result, indent=2, allow_nan=False) + "\n")
    plot(rows, json_path.with_suffix(".png"))
    print()
    print_table(rows)
    for d in result["placement_deltas"]:
        print(f"{d['scene']:11} {d['placement']:8} {d['lights']:7} Δpsnr {_fmt(d['d_psnr'], '+6.2f')} "
              f"Δalb {_fmt(d['d_albedo_psnr'], '+6.2f')} Δnrm {_fmt(d['d_normal_mae_deg'], '+6.2f')}° "
              f"ΔIoU {_fmt(d['d_mask_iou'], '+7.4f')}  {'ok' if d['within_target'] else 'MISS'}")
    print(f"\nwrote {json_path} and {json_path.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
