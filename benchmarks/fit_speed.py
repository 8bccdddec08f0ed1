"""Fit speed at equal accuracy: a preset against its frozen reference, run back to back.

Each run is ``npr-mi fit DATASET OUT --preset P`` in its own process (a fresh, empty
Dr.Jit kernel cache, so compiles count; the same ``--threads``), one after the other and,
with ``--reps`` above 1, alternating.  A run reports the wall seconds of the whole fit and
of each stage (the field's ``fit_stats``), the kernels compiled (Dr.Jit's kernel history:
launches neither in memory nor on disk), the peak resident memory of its process, and the
accuracy of the field on the test views (:func:`npr_mi.eval.evaluate` in this process, the
same code for every field: psnr, albedo PSNR, normal MAE, mask IoU).

``--runs`` names the runs as ``LABEL=PRESET`` or ``LABEL=PRESET@SRC`` — ``SRC`` a source tree
whose ``npr_mi`` the run imports instead of this one (e.g. ``git archive <commit> | tar -x -C
/tmp/base``), so that today's code can be measured against the code it came from.  The first
run is the reference of the ratios.  Writes ``benchmarks/results/fit_speed.json`` and the
markdown table ``fit_speed.md``.

Usage::

    python benchmarks/fit_speed.py DATASET [--runs baseline=baseline default=default]
        [--ref LABEL:REF ...] [--reps 1] [--threads 2] [--out-dir /tmp/npr_mi_fit_speed] [--json PATH]
    python benchmarks/fit_speed.py --merge A.json B.json [--json PATH]   # one table of both
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"

_WORKER = r"""
import json, sys, time
import drjit as dr
import npr_mi
from pathlib import Path
assert Path(npr_mi.__file__).resolve().parent.parent == Path(sys.argv[5]), npr_mi.__file__
from npr_mi.fit import fit
dr.set_thread_count(int(sys.argv[4]))
dr.set_flag(dr.JitFlag.KernelHistory, True)
compiles, launches = 0, 0
def drain():
    global compiles, launches
    for k in dr.kernel_history():
        if k.get("type") == dr.KernelType.JIT:
            launches += 1
            compiles += not (k.get("cache_hit") or k.get("cache_disk"))
import npr_mi.fit.loop as loop
_step = loop.step
def step(st, it):
    out = _step(st, it)
    if it % 5 == 0:
        drain()
    return out
loop.step = step
t = time.perf_counter()
res = fit(sys.argv[1], sys.argv[2], preset=sys.argv[3])
wall = time.perf_counter() - t
drain()
print("FIT_SPEED " + json.dumps({"wall_s": wall, "compiles": compiles, "launches": launches,
                                 "stages": res.stats}))
"""


def run_fit(dataset: Path, out: Path, preset: str, src: str | None, threads: int) -> dict:
    """One fit in a fresh process with an empty kernel cache: timings, compiles, peak RSS."""
    env = dict(os.environ)
    env["DRJIT_CACHE_DIR"] = tempfile.mkdtemp(prefix="npr_mi_fit_speed_cache_")
    # ``python -c`` puts the working directory first on sys.path: run from a neutral one, so
    # that PYTHONPATH decides which npr_mi the run imports
    tree = Path(src).resolve() if src else ROOT
    env["PYTHONPATH"] = str(tree) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-c", _WORKER, str(Path(dataset).resolve()), str(Path(out).resolve()),
           preset, str(threads), str(tree)]
    t = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         cwd=tempfile.gettempdir())
    stdout, stderr = p.communicate()  # communicate reaps the child; its rusage below
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"fit {preset} ({src or 'this tree'}) failed:\n{stderr[-3000:]}")
    line = [ln for ln in stdout.splitlines() if ln.startswith("FIT_SPEED ")][-1]
    rec = json.loads(line[len("FIT_SPEED "):])
    rec["process_wall_s"] = wall
    return rec


def measure(dataset: Path, label: str, preset: str, src: str | None, threads: int, out_dir: Path) -> dict:
    from npr_mi.eval import evaluate

    out = out_dir / f"{label}.npz"
    import resource

    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    rss0 = ru0.ru_maxrss
    rec = run_fit(dataset, out, preset, src, threads)
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    rss1 = ru1.ru_maxrss
    # CPU seconds of the fit process (user + system): less sensitive to other load than wall
    rec["cpu_s"] = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
    # RUSAGE_CHILDREN is the largest child so far: exact for a run that sets a new maximum,
    # an upper bound otherwise (then the earlier maximum, which the report says)
    rec["peak_rss_gb"] = rss1 / 1024 ** 2
    rec["peak_rss_is_upper_bound"] = rss1 == rss0 and rss0 > 0
    ev = evaluate(str(out), str(dataset))
    rec.update({k: ev.get(k) for k in ("psnr", "psnr_fg", "albedo_psnr", "normal_mae_deg",
                                       "depth_rel_err", "mask_iou")})
    rec.update(label=label, preset=preset, src=src or "this tree", threads=threads)
    return rec


def _ref(res: dict, r: dict) -> dict:
    label = res.get("refs", {}).get(r["label"], res["runs"][0]["label"])
    return next((q for q in res["runs"] if q["label"] == label), res["runs"][0])


def print_table(res: dict) -> None:
    sys.path.insert(0, str(ROOT))
    from npr_mi.utils import grid_text

    runs = res["runs"]
    n_st = max(len(r["stages"]) for r in runs)
    print(f"### fit speed — {res['dataset']}, {res['threads']} threads, cold kernel cache per run\n")
    head = ["run", "preset", "code", "fit s", "CPU s"] + [f"stage {i}" for i in range(n_st)] + \
        ["× faster (wall)", "× (CPU)", "vs", "compiles", "peak RSS GB", "psnr", "albedo", "normals °", "IoU"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in runs:
        st = [f"{s['seconds']:.1f} ({grid_text(s['resolution'], s.get('grid'))}"
              f"{ {'refine': ' r', 'band': ' band'}.get(s['kind'], '')}, {s['iterations']})"
              for s in r["stages"]] + ["-"] * (n_st - len(r["stages"]))
        ref = _ref(res, r)
        cells = [r["label"], r["preset"], r["src"], f"{r['wall_s']:.1f}", f"{r['cpu_s']:.1f}"] + st + [
            f"{ref['wall_s'] / r['wall_s']:.2f}", f"{ref['cpu_s'] / r['cpu_s']:.2f}", ref["label"],
            str(r["compiles"]),
            f"{r['peak_rss_gb']:.2f}{'≤' if r.get('peak_rss_is_upper_bound') else ''}",
            f"{r['psnr']:.2f}", f"{r['albedo_psnr']:.2f}", f"{r['normal_mae_deg']:.2f}",
            f"{r['mask_iou']:.4f}"]
        print("| " + " | ".join(cells) + " |")
    print("\nstage cells: wall seconds (grid, steps); × faster: the fit wall (CPU) seconds of the run "
          "named in 'vs' over the run's own.")
    if res.get("note"):
        print(res["note"])
    if res.get("load_avg_at_end"):
        print(f"load average at the end (1, 5, 15 min): {', '.join(f'{x:.1f}' for x in res['load_avg_at_end'])}")


def merge(paths, out: Path) -> int:
    """One result (and table) of the runs of several result files (labels must differ)."""
    from npr_mi.utils import atomic_path

    res = None
    for p in paths:
        r = json.loads(Path(p).read_text())
        if res is None:
            res = r
            continue
        if {q["label"] for q in r["runs"]} & {q["label"] for q in res["runs"]}:
            raise SystemExit(f"--merge: {p} repeats a run label")
        res["runs"] += r["runs"]
        res["refs"] = {**res.get("refs", {}), **r.get("refs", {})}
        res["note"] = " ".join(x for x in (res.get("note"), r.get("note")) if x)
    with atomic_path(out, suffix=".json") as tmp:
        Path(tmp).write_text(json.dumps(res, indent=1, default=float))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _report import print_and_save

    print_and_save(print_table, res, out.with_suffix(".md"))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset", type=Path, nargs="?")
    ap.add_argument("--merge", nargs="+", type=Path, help="result files to merge into one table (no runs)")
    ap.add_argument("--runs", nargs="+", default=["baseline=baseline", "default=default"])
    ap.add_argument("--ref", nargs="*", default=[], metavar="LABEL:REF",
                    help="the run each run's ratios are taken against (default: the first run)")
    ap.add_argument("--reps", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out-dir", type=Path, default=Path(tempfile.gettempdir()) / "npr_mi_fit_speed")
    ap.add_argument("--json", type=Path, default=RESULTS / "fit_speed.json")
    a = ap.parse_args(argv)
    if a.merge:
        return merge(a.merge, a.json)
    if a.dataset is None or not a.dataset.is_dir():
        ap.error(f"dataset: {a.dataset} is not a folder")
    specs = []
    for r in a.runs:
        label, _, rest = r.partition("=")
        preset, _, src = rest.partition("@")
        if not label or not preset:
            ap.error(f"--runs: expected LABEL=PRESET[@SRC], got {r!r}")
        specs.append((label, preset, src or None))
    refs = {}
    for r in a.ref:
        label, _, ref = r.partition(":")
        if label not in [s[0] for s in specs] or ref not in [s[0] for s in specs]:
            ap.error(f"--ref: expected LABEL:REF of two runs, got {r!r}")
        refs[label] = ref
    a.out_dir.mkdir(parents=True, exist_ok=True)
    a.json.parent.mkdir(parents=True, exist_ok=True)
    from npr_mi.utils import atomic_path

    runs = []
    res = {}
    for rep in range(a.reps):
        order = specs if rep % 2 == 0 else specs[::-1]
        for label, preset, src in order:
            rec = measure(a.dataset, label, preset, src, a.threads, a.out_dir)
            rec["rep"] = rep
            runs.append(rec)
            print(f"{label}: {rec['wall_s']:.1f} s ({rec['cpu_s']:.1f} s CPU), psnr {rec['psnr']:.2f}, "
                  f"albedo {rec['albedo_psnr']:.2f}, normals {rec['normal_mae_deg']:.2f}°, "
                  f"IoU {rec['mask_iou']:.4f}", flush=True)
            runs.sort(key=lambda r: ([s[0] for s in specs].index(r["label"]), r["rep"]))
            res = {"dataset": str(a.dataset), "threads": a.threads, "reps": a.reps, "refs": refs,
                   "runs": runs, "load_avg_at_end": os.getloadavg()}
            with atomic_path(a.json, suffix=".json") as tmp:  # kept after every run
                Path(tmp).write_text(json.dumps(res, indent=1, default=float))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _report import print_and_save

    print_and_save(print_table, res, a.json.with_suffix(".md"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
