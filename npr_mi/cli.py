"""The ``npr-mi`` command line: argument parsing and validation, then one library call per verb.

Every verb validates its arguments up front; bad input ends with a one-line
``npr-mi: error: ...`` naming the file or argument and exit status 2.
"""
from __future__ import annotations

import argparse
import os
import sys


class CLIError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


def _int_at_least(name, lo):
    """argparse type: an integer >= ``lo``, with errors naming the argument."""
    def parse(s):
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected an integer, got {s!r}")
        if v < lo:
            raise argparse.ArgumentTypeError(f"{name}: must be >= {lo}, got {v}")
        return v
    return parse


def _positive_int(name):
    return _int_at_least(name, 1)


def _nonneg_int(name):
    return _int_at_least(name, 0)


def _iterations(s):
    """``--iterations N,N,...``: iterations per coarse-to-fine stage."""
    try:
        v = tuple(int(x) for x in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--iterations: expected comma-separated integers, got {s!r}")
    if not v or any(i < 0 for i in v):
        raise argparse.ArgumentTypeError(f"--iterations: expected counts >= 0, got {s!r}")
    return v


def _fit_config(preset_name, iterations):
    """The preset's FitConfig, with ``--iterations`` (one count per stage) applied."""
    from npr_mi.field.config import preset

    cfg = preset(preset_name)
    if iterations is None:
        return cfg
    if len(iterations) != len(cfg.resolutions):
        raise CLIError(f"argument --iterations: preset {preset_name!r} has {len(cfg.resolutions)} stages "
                       f"({', '.join(map(str, cfg.resolutions))}), got {len(iterations)} counts")
    return cfg.replace(iterations=iterations)


from .field.config import PRESETS as FIT_PRESETS  # noqa: E402

# ---------------------------------------------------------------- verbs ---
# Each verb: a `_add_<verb>(sub)` that declares its arguments and a
# `_cmd_<verb>(args)` that validates and calls the library.

VERBS: list = []


def verb(add):
    VERBS.append(add)
    return add


# ======================================================= dataset, demo ===
# `npr-mi dataset SCENE.xml OUT/`: render a scene into a NeRF-layout dataset with ground truth.
# `npr-mi demo`: the default dataset and its contact sheet.

def _dataset_options(sp, defaults):
    sp.add_argument("--views", type=int, default=defaults.views, help="training views on the sphere (default %(default)s)")
    sp.add_argument("--test-views", type=int, default=defaults.test_views,
                    help="test views, consecutive frames of an orbit (default %(default)s)")
    sp.add_argument("--res", type=int, default=defaults.res, help="image width and height (default %(default)s)")
    sp.add_argument("--spp", type=int, default=defaults.spp, help="path-tracing samples per pixel, rounded to the nearest square for the stratified sampler (default %(default)s)")
    sp.add_argument("--seed", type=int, default=defaults.seed, help="seed of cameras and renders (default %(default)s)")
    sp.add_argument("--max-depth", type=int, default=defaults.max_depth,
                    help="path length of the path tracer (default %(default)s: one indirect bounce)")


def _dataset_config(args):
    from npr_mi.data.dataset import DatasetConfig

    return DatasetConfig(views=args.views, test_views=args.test_views, res=args.res, spp=args.spp,
                         seed=args.seed, max_depth=args.max_depth).validate()


@verb
def _add_dataset(sub):
    from npr_mi.data.dataset import DatasetConfig

    sp = sub.add_parser("dataset", help="render a Mitsuba XML scene into a NeRF-layout dataset with ground truth")
    sp.add_argument("scene", metavar="SCENE.xml", help="Mitsuba 3 XML scene")
    sp.add_argument("out", metavar="OUT", help="output folder (written atomically)")
    _dataset_options(sp, DatasetConfig())
    sp.add_argument("--overwrite", action="store_true", help="replace OUT if it is not empty")
    sp.set_defaults(func=_cmd_dataset)


def _cmd_dataset(args):
    from npr_mi.data.dataset import make_dataset

    cfg = _dataset_config(args)
    if not os.path.isfile(args.scene):
        raise CLIError(f"SCENE {args.scene}: no such scene file")
    out = make_dataset(args.scene, args.out, cfg, overwrite=args.overwrite)
    print(f"wrote {out}: {cfg.views} train + {cfg.test_views} test views, {cfg.res}x{cfg.res}, {cfg.spp} spp")
    return 0


@verb
def _add_demo(sub):
    from npr_mi.data.dataset import DatasetConfig

    sp = sub.add_parser("demo", help="the main job on a scene: dataset, fit, eval, every style, summary sheet")
    sp.add_argument("--out", default="out/demo", help="output folder (default %(default)s)")
    sp.add_argument("--scene", default=None, help="Mitsuba XML scene (default scenes/spot.xml)")
    sp.add_argument("--preset", default="default", choices=FIT_PRESETS,
                    help="fit preset (default %(default)s)")
    sp.add_argument("--iterations", type=_iterations, default=None, metavar="N,N,...",
                    help="fit iterations per stage instead of the preset's")
    _dataset_options(sp, DatasetConfig())
    sp.set_defaults(func=_cmd_demo)


def _cmd_demo(args):
    import json
    from pathlib import Path

    from npr_mi.data.dataset import default_scene
    from npr_mi.demo import DemoConfig, run_demo

    cfg = _dataset_config(args)
    scene = Path(args.scene) if args.scene else default_scene()
    if not scene.is_file():
        raise CLIError(f"--scene {scene}: no such scene file")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CLIError(f"--out {out}: exists and is not a directory")
    fit_cfg = _fit_config(args.preset, args.iterations)
    report = run_demo(out, scene, cfg, DemoConfig(preset=args.preset, seed=args.seed), fit_config=fit_cfg)
    keys = ("psnr", "albedo_psnr", "normal_mae_deg", "depth_rel_err", "mask_iou")
    print(json.dumps({k: round(float(report[k]), 4) for k in keys if report.get(k) is not None}))
    return 0


# ============================================================ fit, eval ===
# `npr-mi fit DATASET OUT.npz`: inverse rendering of a field (checkpointed, resumable).
# `npr-mi eval FIT.npz DATASET --json report.json`: accuracy on the test views.

@verb
def _add_fit(sub):
    sp = sub.add_parser("fit", help="fit a field to a dataset by inverse volume rendering")
    sp.add_argument("dataset", metavar="DATASET", help="dataset folder (NeRF layout)")
    sp.add_argument("out", metavar="OUT.npz", help="fitted field file (written atomically)")
    sp.add_argument("--preset", default="default", choices=FIT_PRESETS,
                    help="schedule and loss weights (default %(default)s)")
    sp.add_argument("--resume", action="store_true",
                    help="continue from OUT.npz.ckpt.npz, the checkpoint of the last finished stage")
    sp.add_argument("--seed", type=_nonneg_int("--seed"), default=0, help="seed of the ray batches")
    sp.add_argument("--no-specular", action="store_true",
                    help="diffuse model only (no roughness grid, no specular lobe)")
    sp.add_argument("--hide-lights", action="store_true",
                    help="ignore lights.json and estimate an SH environment (plus one sun)")
    sp.add_argument("--iterations", type=_iterations, default=None, metavar="N,N,...",
                    help="iterations per stage instead of the preset's")
    sp.set_defaults(func=_cmd_fit)


def _cmd_fit(args):
    from pathlib import Path

    from npr_mi.field.fit import fit

    ds = Path(args.dataset)
    if not ds.is_dir():
        raise CLIError(f"DATASET {ds}: no such dataset folder")
    if not (ds / "transforms_train.json").is_file():
        raise CLIError(f"DATASET {ds}: no transforms_train.json")
    out = Path(args.out)
    if out.suffix != ".npz":
        raise CLIError(f"OUT {out}: expected a .npz file name")
    if out.exists() and out.is_dir():
        raise CLIError(f"OUT {out}: is a directory")
    cfg = _fit_config(args.preset, args.iterations)
    res = fit(ds, out, preset=args.preset, resume=args.resume, seed=args.seed, config=cfg,
              specular=False if args.no_specular else None, hide_lights=args.hide_lights)
    for s in res.stats:
        print(f"stage {s['stage']} {s['resolution']}^3: {s['iterations']} it, {s['seconds']:.1f} s, "
              f"train PSNR {s['psnr']:.2f} dB")
    print(f"wrote {out}")
    return 0


@verb
def _add_eval(sub):
    sp = sub.add_parser("eval", help="measure a fitted field on a dataset's test views")
    sp.add_argument("fit", metavar="FIT.npz", help="fitted field file")
    sp.add_argument("dataset", metavar="DATASET", help="dataset folder with ground truth")
    sp.add_argument("--json", default=None, metavar="REPORT.json", help="write the report here")
    sp.add_argument("--split", default="test", help="split to measure (default %(default)s)")
    sp.add_argument("--max-views", type=_positive_int("--max-views"), default=None,
                    help="measure only the first N views")
    sp.set_defaults(func=_cmd_eval)


def _cmd_eval(args):
    import json
    from pathlib import Path

    from npr_mi.eval import evaluate
    from npr_mi.utils import atomic_path

    if not Path(args.fit).is_file():
        raise CLIError(f"FIT {args.fit}: no such file")
    if not Path(args.dataset).is_dir():
        raise CLIError(f"DATASET {args.dataset}: no such dataset folder")
    rep = evaluate(args.fit, args.dataset, split=args.split, max_views=args.max_views)
    keys = ("psnr", "psnr_fg", "albedo_psnr", "normal_mae_deg", "depth_rel_err", "mask_iou",
            "render_ms_per_frame", "fit_seconds")
    for k in keys:
        v = rep.get(k)
        print(f"{k:>20s}: {v:.4g}" if isinstance(v, float) else f"{k:>20s}: {v}")
    if args.json:
        with atomic_path(args.json, suffix=".json") as tmp:
            Path(tmp).write_text(json.dumps(rep, indent=2))
        print(f"wrote {args.json}")
    return 0


# ------------------------------------------------------------ export-mesh ---
@verb
def _add_export_mesh(sub):
    sp = sub.add_parser("export-mesh", help="marching-cubes mesh of a fitted field (PLY/OBJ/GLB)")
    sp.add_argument("fit", help="fitted field (.npz)")
    sp.add_argument("out", help="output mesh (.ply, .obj, .glb)")
    sp.add_argument("--level", default="auto",
                    help="density iso-level, or 'auto' (a fitted field: the level whose grazing rays "
                         "gather opacity 1/2; otherwise half the 99th-percentile density)")
    sp.set_defaults(func=_cmd_export_mesh)


def _cmd_export_mesh(args):
    from .field.export import export_mesh
    from .field.io import load_field

    if args.level != "auto":
        try:
            args.level = float(args.level)
        except ValueError:
            raise CLIError(f"argument --level: expected 'auto' or a number, got {args.level!r}")
    if not os.path.isfile(args.fit):
        raise CLIError(f"{args.fit}: no such fit file")
    info = export_mesh(load_field(args.fit), args.out, level=args.level)
    print(f"wrote {info['path']}: {info['vertices']} vertices, {info['faces']} faces, level {info['level']:.4g}")
    return 0


# ================================================================ render ===
# `npr-mi render FIT.npz --style gooch --light point:2,3,4 --views orbit:8 --out DIR`:
# a fitted field's AOVs shaded in a style (or the raw AOVs), PNG per view (+ EXR for raw AOVs).

RENDER_STYLES = ("rgb", "albedo", "depth", "normal", "roughness", "blinn_phong", "specular", "gooch", "toon",
                 "lines")


@verb
def _add_render(sub):
    sp = sub.add_parser("render", help="render a fitted field in a style (PNG; EXR for raw AOVs)")
    sp.add_argument("fit", metavar="FIT.npz", help="fitted field file")
    sp.add_argument("--style", default="gooch", choices=RENDER_STYLES, help="style (default %(default)s)")
    sp.add_argument("--light", default="headlight", metavar="point:x,y,z|dir:x,y,z|headlight",
                    help="the light of the shading styles (default %(default)s)")
    sp.add_argument("--views", default="orbit:8", metavar="test|orbit:N",
                    help="the dataset's test cameras or N orbit views (default %(default)s)")
    sp.add_argument("--dataset", default=None, metavar="DATASET",
                    help="dataset folder: the cameras of --views test, the camera path of its test orbit for orbit:N")
    sp.add_argument("--res", type=_positive_int("--res"), default=None,
                    help="image width in pixels (default: the dataset's, 256 for orbits without a dataset)")
    sp.add_argument("--background", default="1,1,1", metavar="R,G,B",
                    help="linear RGB behind the object (default %(default)s)")
    sp.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="a style parameter, e.g. shininess=64, preset=paper, thresholds=0,0.5 (repeatable)")
    sp.add_argument("--spp", type=_positive_int("--spp"), default=1, help="rays per pixel (default 1)")
    sp.add_argument("--edges", default=None, choices=("none", "sobel", "canny", "scan-sigma", "scan-opacity"),
                    help="silhouette lines: on the depth map (sobel, canny) or the volumetric scan "
                         "(default: scan-opacity for --style lines, none otherwise)")
    sp.add_argument("--creases", default="none", choices=("sobel", "canny", "none"),
                    help="crease lines from the normal map (default %(default)s)")
    sp.add_argument("--line-weight", default="1,1", metavar="A,B",
                    help="line width in pixels at the nearest,farthest depth (default %(default)s)")
    sp.add_argument("--line-style", default="euclidean", choices=("euclidean", "manhattan"),
                    help="spot shape of the strokes (default %(default)s)")
    sp.add_argument("--out", required=True, metavar="DIR", help="output folder")
    sp.add_argument("--video", default=None, metavar="OUT.mp4|OUT.gif",
                    help="also write the views, in order, as an MP4 or GIF video")
    sp.add_argument("--fps", type=float, default=None, help="frames per second of --video (default 12)")
    sp.set_defaults(func=_cmd_render)


def _cmd_render(args):
    from pathlib import Path

    from npr_mi.stylize import parse_background, parse_views, render_fit, style_params
    from npr_mi.shading.lights import parse_light

    if not Path(args.fit).is_file():
        raise CLIError(f"FIT {args.fit}: no such file")
    try:
        parse_light(args.light)
    except ValueError as e:
        raise CLIError(f"argument --light: {e}")
    try:
        kind, _ = parse_views(args.views)
    except ValueError as e:
        raise CLIError(f"argument --views: {e}")
    if args.dataset is not None and not Path(args.dataset).is_dir():
        raise CLIError(f"argument --dataset: {args.dataset}: no such dataset folder")
    if args.video is not None:
        from npr_mi.video import check_video_path

        try:
            check_video_path(args.video)
        except ValueError as e:
            raise CLIError(f"argument --{e}")
    if args.fps is not None and not (args.fps > 0 and args.fps < float("inf")):
        raise CLIError(f"argument --fps: must be a finite number > 0, got {args.fps}")
    try:
        bg = parse_background(args.background)
    except ValueError as e:
        raise CLIError(f"argument --background: {e}")
    params = {}
    for item in args.param:
        name, eq, value = item.partition("=")
        if not eq or not name.strip():
            raise CLIError(f"argument --param: expected NAME=VALUE, got {item!r}")
        params[name.strip()] = value.strip()
    if params:
        if args.style not in ("blinn_phong", "specular", "gooch", "toon"):
            raise CLIError(f"argument --param: style {args.style} takes no parameters")
        try:
            style_params(args.style, params)
        except ValueError as e:
            raise CLIError(f"argument --{e}")
    from npr_mi.edges import LinesConfig, parse_line_weight

    try:
        weight = parse_line_weight(args.line_weight)
    except ValueError as e:
        raise CLIError(f"argument --line-weight: {e}")
    edges = args.edges or ("scan-opacity" if args.style == "lines" else "none")
    if (edges != "none" or args.creases != "none") and args.style not in (
            "blinn_phong", "specular", "gooch", "toon", "lines"):
        raise CLIError(f"argument --edges/--creases: lines are drawn on the shaded styles and 'lines', "
                       f"not {args.style}")
    lines = LinesConfig(edges=edges, creases=args.creases, line_weight=weight, line_style=args.line_style)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CLIError(f"argument --out: {out} exists and is not a folder")
    files = render_fit(args.fit, style=args.style, out_dir=out, light=args.light, views=args.views,
                       res=args.res, background=bg, params=params, dataset=args.dataset, spp=args.spp,
                       lines=lines, video=args.video, fps=args.fps)
    n = sum(1 for f in files if Path(f).suffix == ".png")
    print(f"wrote {n} {args.style} view(s) to {out}")
    if args.video is not None:
        print(f"wrote {args.video}")
    return 0


# ----------------------------------------------------------------- main ---
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="npr-mi", description=__doc__.splitlines()[0])
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant (default: $NPR_MI_VARIANT or llvm_ad_rgb)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    for add in VERBS:
        add(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.quiet:
        os.environ["NPR_MI_QUIET"] = "1"
    try:
        import npr_mi

        npr_mi.set_variant(args.variant)
        return int(args.func(args) or 0)
    except (CLIError, ValueError, FileNotFoundError, PermissionError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"npr-mi: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
