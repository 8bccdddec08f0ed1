"""What the ambient-occlusion and one-bounce grids cost: one refresh of a fitted field's light
grids with each term off and on, and how many lattice points the terms march.

For every ``FIELD.npz`` given, the field's shading model is rebuilt (its dataset lights from
its meta) and :meth:`ShadingModel.refresh_shadows` is timed at ``--res`` (the occlusion and one-bounce grids at ``--transport-res``) with

* ``shadows``  — the direct lights' transmittance grids only (the default fit);
* ``ao``       — plus the occlusion grid;
* ``ao+bounce``— plus the one-bounce grid (the same march);

after one untimed refresh of each (the kernels compile once).  ``--directions`` sets the
gathering directions per point.  What the terms gain in accuracy comes from fits:
``benchmarks/lights.py --config`` with ``{"ambient_occlusion": true, "interreflection": true}``.

Writes ``benchmarks/results/transport.json``.

Usage::

    python benchmarks/transport.py FIELD.npz [FIELD.npz ...] [--res 128] [--transport-res 128] [--directions 32] [--reps 3]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import npr_mi  # noqa: E402,F401
from npr_mi.field.io import load_field  # noqa: E402
from npr_mi.field.shading_model import ShadingModel  # noqa: E402
from npr_mi.utils import atomic_path  # noqa: E402

VARIANTS = {"shadows": (False, False), "ao": (True, False), "ao+bounce": (True, True)}


def time_field(path: Path, res: int, transport_res: int, directions: int, reps: int) -> dict:
    field = load_field(path)
    model = ShadingModel.from_field(field)
    model.transport_directions = int(directions)
    model.transport_res = int(transport_res)
    row = {"grid": None, "shell_points": None}
    for name, (ao, bounce) in VARIANTS.items():
        model.ambient_occlusion, model.interreflection = ao, bounce
        model.refresh_shadows(res)  # compiles
        times = [model.refresh_shadows(res) for _ in range(reps)]
        row[name] = {"seconds": times, "median_s": float(np.median(times))}
        print(f"  {path.name:32s} {name:10s} {np.median(times):6.2f} s", flush=True)
    if "ao" in model.shadow:
        row["grid"] = [int(n) for n in model.shadow["ao"].tensor().shape[:3]]
    row["shell_points"] = model.transport_points
    base = row["shadows"]["median_s"]
    row["ratio_to_shadows"] = {k: row[k]["median_s"] / base for k in VARIANTS if base > 0}
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("fields", nargs="+", help="fitted fields (.npz)")
    ap.add_argument("--res", type=int, default=128, help="light-grid resolution (the presets' light_grid_res)")
    ap.add_argument("--transport-res", type=int, default=128, help="their lattice (the presets' transport_res)")
    ap.add_argument("--directions", type=int, default=32, help="gathering directions per point")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "transport.json"))
    args = ap.parse_args(argv)
    out = {"res": args.res, "transport_res": args.transport_res, "directions": args.directions, "reps": args.reps, "fields": {}}
    for f in args.fields:
        p = Path(f)
        if not p.is_file():
            print(f"error: {p}: no such field", file=sys.stderr)
            return 2
        out["fields"][p.stem] = time_field(p, args.res, args.transport_res, args.directions, args.reps)
    res_path = Path(args.results)
    res_path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(res_path, suffix=".json") as tmp:
        Path(tmp).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {res_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
