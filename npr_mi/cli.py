"""The ``npr-mi`` command line: argument parsing and validation, then one library call per verb.

Every verb validates its arguments up front; bad input ends with a one-line
``npr-mi: error: ...`` naming the file or argument and exit status 2.
"""
from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import textwrap


class CLIError(Exception):
    """A user-facing error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with the CLI's error format: one line ``npr-mi: error: ...`` and exit status 2."""

    def error(self, message):
        import re

        verb = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        where = f" {verb}" if verb else ""
        message = re.sub(r"^argument (\S+): \1: ", r"argument \1: ", message)  # the type's message names it too
        self.exit(2, f"npr-mi: error: {verb + ': ' if verb else ''}{message} (see npr-mi{where} --help)\n")


#: Upper bounds of the size arguments, checked before anything is allocated.
MAX_RENDER_RES = 4096
MAX_RENDER_SPP = 64
MAX_RENDER_RAYS = 1 << 26      # res² · spp rays of one view
MAX_LINE_WEIGHT = 32.0          # pixels; a stroke of width w visits (2w+1)² offsets of every pixel
MAX_VIEWS = 3600
from .video import MAX_FPS, MIN_FPS  # noqa: E402,F401  (the frame rates a video accepts)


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
    if sum(v) == 0:
        raise argparse.ArgumentTypeError(f"--iterations: at least one stage needs iterations > 0, got {s!r} "
                                         f"(a fit without iterations has nothing to measure)")
    if any(i > 10_000_000 for i in v):
        raise argparse.ArgumentTypeError(f"--iterations: at most 10000000 per stage, got {s!r}")
    return v


def _fit_config(preset_name, iterations, config_path=None):
    """The preset's FitConfig, with the fields of ``--config`` and ``--iterations`` (one count per
    stage) applied."""
    from npr_mi.fit.config import FitConfig, preset

    cfg = preset(preset_name)
    if config_path is not None:
        import json

        try:
            text = open(config_path, encoding="utf-8").read()
        except OSError as e:
            raise CLIError(f"--config {config_path}: cannot be read ({e.strerror or type(e).__name__})")
        try:
            d = json.loads(text)
        except ValueError as e:
            raise CLIError(f"--config {config_path}: not valid JSON ({str(e).splitlines()[0]})")
        try:
            cfg = FitConfig.from_dict(d, base=cfg)
        except (ValueError, TypeError) as e:
            raise CLIError(f"--config {config_path}: {str(e).splitlines()[0]}")
    if iterations is not None:
        if len(iterations) != len(cfg.resolutions):
            raise CLIError(f"argument --iterations: preset {preset_name!r} has {len(cfg.resolutions)} stages "
                           f"({', '.join(map(str, cfg.resolutions))}), got {len(iterations)} counts")
        cfg = cfg.replace(iterations=iterations)
    if sum(cfg.iterations) + int(getattr(cfg, "refine_iterations", 0) or 0) <= 0:
        what = "--config" if iterations is None else "--iterations"
        raise CLIError(f"argument {what}: the fit has no iterations at all (a fit without iterations has "
                       f"nothing to measure)")
    return cfg


from .fit.config import PRESET_DESCRIPTIONS, PRESETS as FIT_PRESETS  # noqa: E402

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
    sp.add_argument("--radius", type=float, default=defaults.radius, metavar="R",
                    help="camera distance in half-extents of the scene's box (default: "
                         + ("%(default)s" if defaults.radius is not None else "the distance set by --fill") + ")")
    sp.add_argument("--fill", type=float, default=defaults.fill, metavar="F",
                    help="without --radius: median share of the picture the object covers (default %(default)s)")


def _dataset_config(args):
    from npr_mi.data.dataset import DatasetConfig

    return DatasetConfig(views=args.views, test_views=args.test_views, res=args.res, spp=args.spp,
                         seed=args.seed, max_depth=args.max_depth, radius=args.radius,
                         fill=args.fill).validate()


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

    from npr_mi.utils import check_output

    cfg = _dataset_config(args)
    if not os.path.isfile(args.scene):
        raise CLIError(f"SCENE {args.scene}: no such scene file")
    check_output(args.out, "OUT", _scene_inputs(args.scene), folder=True, replaces=True)
    out = make_dataset(args.scene, args.out, cfg, overwrite=args.overwrite)
    print(f"wrote {out}: {cfg.views} train + {cfg.test_views} test views, {cfg.res}x{cfg.res}, {cfg.spp} spp")
    return 0


def _scene_inputs(scene):
    """``(label, path)`` of a scene file and every file it references (meshes, textures, includes)."""
    from npr_mi.pipeline import scene_files

    try:
        files = scene_files(scene)
    except (OSError, ValueError):  # reported with its file name when the scene is loaded
        files = [scene]
    return [("SCENE", scene)] + [("SCENE file", f) for f in files if str(f) != str(scene)]


@verb
def _add_demo(sub):
    from npr_mi.data.dataset import DatasetConfig
    from npr_mi.demo import DEMO_RADIUS

    sp = sub.add_parser("demo", help="the main job on a scene: dataset, fit, eval, every style, summary sheet")
    sp.add_argument("--out", default="out/demo", help="output folder (default %(default)s)")
    sp.add_argument("--scene", default=None, help="Mitsuba XML scene (default scenes/spot.xml)")
    sp.add_argument("--preset", default="default", choices=FIT_PRESETS,
                    help="fit preset (default %(default)s)")
    sp.add_argument("--iterations", type=_iterations, default=None, metavar="N,N,...",
                    help="fit iterations per stage instead of the preset's")
    _dataset_options(sp, DatasetConfig(radius=DEMO_RADIUS))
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
    from npr_mi.utils import check_output

    out = check_output(args.out, "--out", _scene_inputs(scene), folder=True)
    fit_cfg = _fit_config(args.preset, args.iterations)
    report = run_demo(out, scene, cfg, DemoConfig(preset=args.preset, seed=args.seed), fit_config=fit_cfg)
    keys = ("psnr", "albedo_psnr", "normal_mae_deg", "depth_rel_err", "mask_iou")
    vals = {k: float(report[k]) for k in keys if isinstance(report.get(k), (int, float))}
    print(json.dumps({k: round(v, 4) if math.isfinite(v) else None for k, v in vals.items()}, allow_nan=False))
    return 0


# ============================================================ fit, eval ===
# `npr-mi fit DATASET OUT.npz`: inverse rendering of a field (checkpointed, resumable).
# `npr-mi eval FIT.npz DATASET --json report.json`: accuracy on the test views.

@verb
def _add_fit(sub):
    sp = sub.add_parser("fit", help="fit a field to a dataset by inverse volume rendering",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        epilog="presets:\n" + "\n".join(
                            textwrap.fill(f"{n}: {d}", 96, initial_indent="  ", subsequent_indent="    ")
                            for n, d in PRESET_DESCRIPTIONS.items()))
    sp.add_argument("dataset", metavar="DATASET", nargs="?", help="dataset folder (NeRF layout)")
    sp.add_argument("out", metavar="OUT.npz", nargs="?", help="fitted field file (written atomically)")
    sp.add_argument("--preset", default="default", choices=FIT_PRESETS,
                    help="schedule and loss weights (default %(default)s)")
    sp.add_argument("--config", default=None, metavar="CONFIG.json",
                    help="JSON object of FitConfig fields overriding the preset's (see --print-config)")
    sp.add_argument("--print-config", action="store_true",
                    help="print the resolved fit config (preset, --config, --iterations) as JSON and exit")
    sp.add_argument("--resume", action="store_true",
                    help="continue from OUT.npz.ckpt.npz, the checkpoint of the last finished stage")
    sp.add_argument("--seed", type=_nonneg_int("--seed"), default=0, help="seed of the ray batches")
    sp.add_argument("--no-specular", action="store_true",
                    help="diffuse model only (no roughness grid, no specular lobe)")
    sp.add_argument("--hide-lights", action="store_true",
                    help="ignore lights.json and estimate an SH environment (plus one sun)")
    sp.add_argument("--iterations", type=_iterations, default=None, metavar="N,N,...",
                    help="iterations per stage instead of the preset's")
    sp.add_argument("--bbox", type=_bbox_arg, default=None, metavar="XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
                    help="box of the field, e.g. --bbox=-1.5,-1.5,-1.5,1.5,1.5,1.5 (default: a cube "
                         "around the visual hull of the masks)")
    _reader_options(sp)
    sp.set_defaults(func=_cmd_fit)


def _bbox_arg(s):
    """``--bbox XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX``."""
    from npr_mi.data.bbox import parse_bbox

    try:
        return parse_bbox(s)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"--bbox: {e}")


def _reader_options(sp):
    """Options of the dataset readers (masks of RGB images, paths leaving the dataset folder)."""
    sp.add_argument("--mask-from-background", default=None, metavar="COLOR",
                    help="object masks of RGB images on a plain background: the background colour as "
                         "stored in the files (R,G,B in [0, 1], #rrggbb, white or black)")
    sp.add_argument("--tolerance", type=float, default=None,
                    help="per-channel tolerance of --mask-from-background (default 0.04)")
    sp.add_argument("--allow-outside-paths", action="store_true",
                    help="accept absolute paths and paths leaving the dataset folder in its files")


def _read_dataset(args, split, gt: bool = True):
    """Load ``args.dataset`` (any supported layout) with the reader options (``gt``: with its
    per-view ground truth)."""
    from npr_mi.data.parsers import DEFAULT_TOLERANCE, load_dataset

    if args.tolerance is not None and args.mask_from_background is None:
        raise CLIError("argument --tolerance: only meaningful with --mask-from-background")
    tol = DEFAULT_TOLERANCE if args.tolerance is None else args.tolerance
    if not 0.0 <= tol < 1.0:
        raise CLIError(f"argument --tolerance: expected a number in [0, 1), got {args.tolerance}")
    return load_dataset(args.dataset, split, gt=gt, mask_from_background=args.mask_from_background,
                        tolerance=tol, allow_outside_paths=args.allow_outside_paths)


def _cmd_fit(args):
    from pathlib import Path

    from npr_mi.fit import fit

    cfg = _fit_config(args.preset, args.iterations, args.config)
    if args.print_config:
        import json

        print(json.dumps(cfg.to_dict(), indent=2))
        return 0
    if args.dataset is None or args.out is None:
        raise CLIError("the following arguments are required: DATASET, OUT.npz")
    ds = Path(args.dataset)
    if not ds.is_dir():
        raise CLIError(f"DATASET {ds}: no such dataset folder")
    out = Path(args.out)
    if out.suffix != ".npz":
        raise CLIError(f"OUT {out}: expected a .npz file name")
    from npr_mi.utils import check_output

    check_output(out, "OUT", [("DATASET", ds)])
    args.output = f"OUT {out}"
    data = _read_dataset(args, "train", gt=False)  # a fit reads no ground truth
    res = fit(data, out, preset=args.preset, resume=args.resume, seed=args.seed, config=cfg,
              specular=False if args.no_specular else None, hide_lights=args.hide_lights,
              bbox=args.bbox)
    for s in res.stats:
        print(stage_line(s))
    from npr_mi.shading.lights import fitted_lights_text

    lights = fitted_lights_text(res.field.meta)
    if lights:
        print(lights)
    print(f"wrote {out}")
    return 0


def stage_line(s: dict) -> str:
    """The line ``npr-mi fit`` prints for a stage entry of :attr:`FitResult.stats`."""
    psnr = s.get("psnr")
    psnr = f"{psnr:.2f} dB" if isinstance(psnr, (int, float)) and psnr == psnr and abs(psnr) != float("inf") \
        else "n/a (no iterations)"
    its = f"{s['iterations']} it" if s.get("planned", s["iterations"]) == s["iterations"] else \
        f"{s['iterations']} of {s['planned']} it (loss flat)"
    return f"stage {s['stage']} {stage_name(s)}: {its}, {s['seconds']:.1f} s, train PSNR {psnr}"


def stage_name(s: dict) -> str:
    """``64^3`` for a grid stage, ``128^3 band`` / ``128^3 refine`` for the stages after the grids;
    ``80x126x128`` (X x Y x Z voxels) for a grid of the box's aspect."""
    from npr_mi.utils import grid_text

    kind = s.get("kind", "grid")
    return grid_text(s["resolution"], s.get("grid"), cube="^3", times="x") + ("" if kind == "grid" else f" {kind}")


@verb
def _add_eval(sub):
    sp = sub.add_parser("eval", help="measure a fitted field on a dataset's test views")
    sp.add_argument("fit", metavar="FIT.npz", help="fitted field file")
    sp.add_argument("dataset", metavar="DATASET", help="dataset folder with ground truth")
    sp.add_argument("--json", default=None, metavar="REPORT.json", help="write the report here")
    sp.add_argument("--split", default="test", help="split to measure (default %(default)s)")
    sp.add_argument("--max-views", type=_positive_int("--max-views"), default=None,
                    help="measure only the first N views")
    sp.add_argument("--light", default=None, choices=("dataset", "fitted"),
                    help="lights that re-shade the test views: the dataset's, or those the fit estimated "
                         "and saved in FIT (default: the dataset's when it has usable ones, else fitted)")
    _reader_options(sp)
    sp.set_defaults(func=_cmd_eval)


def _cmd_eval(args):
    from pathlib import Path

    from npr_mi.eval import evaluate
    from npr_mi.field.io import load_field
    from npr_mi.utils import check_output, finite_json, note, write_json

    if not Path(args.fit).is_file():
        raise CLIError(f"FIT {args.fit}: no such file")
    if not Path(args.dataset).is_dir():
        raise CLIError(f"DATASET {args.dataset}: no such dataset folder")
    if args.json is not None:
        check_output(args.json, "--json", [("FIT", args.fit), ("DATASET", args.dataset)])
    field = load_field(args.fit)
    if field.albedo is None:
        raise CLIError(f"FIT {args.fit}: holds density only (no albedo grid): eval re-shades the test views "
                       f"with a fitted appearance; measure a field written by npr-mi fit")
    if args.light == "fitted" and "fit_config" not in (field.meta or {}):
        raise CLIError(f"argument --light: FIT {args.fit} was not written by npr-mi fit, so it carries no lights")
    ds = _read_dataset(args, args.split)
    if args.light == "dataset":
        from npr_mi.shading.lights import model_lights

        if not model_lights(ds.lights):
            raise CLIError(f"argument --light: DATASET {args.dataset} has no lights the model can shade with "
                           f"(no lights.json or an unsupported emitter); use --light fitted")
    rep = evaluate(field, ds, split=args.split, max_views=args.max_views, lights=args.light or "auto")
    rep, nulled = finite_json(rep)
    keys = ("psnr", "psnr_fg", "albedo_psnr", "normal_mae_deg", "depth_rel_err", "mask_iou",
            "render_ms_per_frame", "fit_seconds")
    for k in keys:
        v = rep.get(k)
        print(f"{k:>20s}: {v:.4g}" if isinstance(v, float) else f"{k:>20s}: {v}")
    print(f"{'lights':>20s}: {rep.get('lights')}")
    for k in nulled:
        note(f"{k} is not a finite number (nothing to measure it on) and is reported as null")
    if args.json:
        write_json(args.json, rep)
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
    from .field.export import MESH_FORMATS
    from .utils import check_output

    if not os.path.isfile(args.fit):
        raise CLIError(f"{args.fit}: no such fit file")
    ext = os.path.splitext(args.out)[1].lower()
    if ext not in MESH_FORMATS:
        raise CLIError(f"OUT {args.out}: unsupported mesh format {ext or '(none)'!r} "
                       f"(use {', '.join(MESH_FORMATS)})")
    check_output(args.out, "OUT", [("FIT", args.fit)])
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
    sp.add_argument("--light", default="headlight", metavar="point:x,y,z|dir:x,y,z|headlight|fitted",
                    help="the light of the shading styles; 'fitted': the direction of the sun a fit with "
                         "hidden lights estimated (default %(default)s)")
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
    sp.add_argument("--creases", default="none", choices=("sobel", "canny", "volume", "none"),
                    help="crease lines: on the normal map (sobel, canny) or from the dihedral angle of the "
                         "field's own normals at the visible surface (volume) (default %(default)s)")
    sp.add_argument("--crease-angle", default=None, metavar="DEG",
                    help="--creases volume: dihedral angle in degrees above which an edge is a crease "
                         "(default 30)")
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
    if args.light.strip().lower() == "fitted":
        from npr_mi.field.io import load_field
        from npr_mi.shading.lights import fitted_light

        try:
            args.light = fitted_light(load_field(args.fit).meta).spec()
        except ValueError as e:
            raise CLIError(f"argument --light: FIT {args.fit}: {str(e).removeprefix('light: ')}")
    try:
        parse_light(args.light)
    except ValueError as e:
        raise CLIError(f"argument --light: {e}")
    try:
        kind, n_views = parse_views(args.views)
    except ValueError as e:
        raise CLIError(f"argument --views: {e}")
    if n_views is not None and n_views > MAX_VIEWS:
        raise CLIError(f"argument --views: at most orbit:{MAX_VIEWS}, got {args.views!r}")
    if args.res is not None and args.res > MAX_RENDER_RES:
        raise CLIError(f"argument --res: at most {MAX_RENDER_RES} pixels, got {args.res}")
    if args.spp > MAX_RENDER_SPP:
        raise CLIError(f"argument --spp: at most {MAX_RENDER_SPP} rays per pixel, got {args.spp}")
    if args.res is not None and args.res * args.res * args.spp > MAX_RENDER_RAYS:
        raise CLIError(f"argument --spp: at most {max(1, MAX_RENDER_RAYS // (args.res * args.res))} at --res "
                       f"{args.res} (res² x spp <= {MAX_RENDER_RAYS} rays per view), got {args.spp}")
    if args.dataset is not None and not Path(args.dataset).is_dir():
        raise CLIError(f"argument --dataset: {args.dataset}: no such dataset folder")
    if args.video is not None:
        from npr_mi.video import check_video_path

        try:
            check_video_path(args.video)
        except ValueError as e:
            raise CLIError(f"argument --{e}")
    if args.fps is not None and not (MIN_FPS <= args.fps <= MAX_FPS):
        raise CLIError(f"argument --fps: expected a number in [{MIN_FPS:g}, {MAX_FPS:g}] frames per second, "
                       f"got {args.fps:g}")
    if args.fps is not None and args.video is None:
        raise CLIError("argument --fps: only meaningful with --video")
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
    from npr_mi.shading.formulas import STYLES as SHADED_STYLES

    if params and args.style not in SHADED_STYLES:
        raise CLIError(f"argument --param: style {args.style} takes no parameters")
    style = None  # the style's typed parameters, built once here and passed down
    if args.style in SHADED_STYLES:
        try:
            style = style_params(args.style, params)
        except ValueError as e:
            raise CLIError(f"argument --{e}")
    from npr_mi.edges import LinesConfig, parse_line_weight

    try:
        weight = parse_line_weight(args.line_weight)
    except ValueError as e:
        raise CLIError(f"argument --line-weight: {e}")
    if max(weight) > MAX_LINE_WEIGHT:
        raise CLIError(f"argument --line-weight: at most {MAX_LINE_WEIGHT:g} pixels, got {args.line_weight!r}")
    edges = args.edges or ("scan-opacity" if args.style == "lines" else "none")
    if (edges != "none" or args.creases != "none") and args.style not in tuple(SHADED_STYLES) + ("lines",):
        raise CLIError(f"argument --edges/--creases: lines are drawn on the shaded styles and 'lines', "
                       f"not {args.style}")
    crease = {}
    if args.crease_angle is not None:
        if args.creases != "volume":
            raise CLIError("argument --crease-angle: only meaningful with --creases volume")
        try:
            ang = float(args.crease_angle)
        except ValueError:
            ang = float("nan")
        if not (0.0 < ang < 180.0):
            raise CLIError(f"argument --crease-angle: expected degrees in (0, 180), got {args.crease_angle!r}")
        crease["crease_angle"] = ang
    lines = LinesConfig(edges=edges, creases=args.creases, line_weight=weight, line_style=args.line_style,
                        crease=crease)
    from npr_mi.utils import check_output

    inputs = [("FIT", args.fit), ("--dataset", args.dataset)]
    out = check_output(args.out, "--out", inputs, folder=True)
    if args.video is not None:
        check_output(args.video, "--video", inputs)
    if args.style == "rgb":
        from npr_mi.field.io import load_field

        if load_field(args.fit).albedo is None:
            raise CLIError(f"FIT {args.fit}: holds density only (no albedo grid), so it has no appearance to "
                           f"render in style rgb; use a geometric style (depth, normal, gooch, lines...)")
    files = _render_swapped(out, lambda tmp: render_fit(
        args.fit, style=args.style, out_dir=tmp, light=args.light, views=args.views, res=args.res,
        background=bg, params=style, dataset=args.dataset, spp=args.spp, lines=lines, video=args.video,
        fps=args.fps), keep=[p for _, p in inputs if p])
    n = sum(1 for f in files if Path(f).suffix == ".png")
    print(f"wrote {n} {args.style} view(s) to {out}")
    if args.video is not None:
        print(f"wrote {args.video}")
    return 0


_RENDER_FILE = None  # compiled on first use: the names render writes, <style>_<i:03d>.png/.exr


def _render_swapped(out, render, keep=()):
    """Run ``render(tmp)`` into a temporary folder inside ``out``, then put its files in place.

    The files of the earlier render in ``out`` (those its ``render.json`` lists, and any
    ``<style>_<NNN>.png/.exr``) are removed first, so ``out`` never mixes frames of two
    runs; other files are kept, and so are the paths in ``keep`` (the inputs).  On
    failure or interruption nothing of the new render is left.
    """
    import json
    import re
    import shutil
    import tempfile
    from pathlib import Path

    from npr_mi.utils import raise_if_interrupted, remove_stale_temporaries, temp_prefix, write_json

    global _RENDER_FILE
    if _RENDER_FILE is None:
        _RENDER_FILE = re.compile(rf"^(?:{'|'.join(map(re.escape, RENDER_STYLES))})_\d{{3,}}\.(?:png|exr)$")
    out = Path(out)
    for k in keep:
        rk = Path(os.path.realpath(k))
        if rk.parent == Path(os.path.realpath(out)) and (_RENDER_FILE.match(rk.name) or rk.name == "render.json"):
            raise CLIError(f"--out {out}: holds the input {k} under the name of a render output; "
                           f"write the render elsewhere")
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out / "render")
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(out / "render"), dir=out))
    try:
        try:
            files = render(tmp)
        except ValueError as e:  # an output error names the temporary folder: name --out instead
            if str(tmp) in str(e):
                raise type(e)(str(e).replace(str(tmp), str(out))) from None
            raise
        info_path = tmp / "render.json"
        info = json.loads(info_path.read_text()) if info_path.is_file() else {}
        new = sorted(p.name for p in tmp.iterdir() if p.is_file() and p.name != "render.json")
        info["files"] = new
        write_json(info_path, info)
        keep = {Path(os.path.realpath(k)) for k in keep}
        old = set()
        try:
            listed = json.loads((out / "render.json").read_text()).get("files", [])
            old |= {str(f) for f in listed if isinstance(f, str) and "/" not in f and f not in ("", ".", "..")}
        except (OSError, ValueError, AttributeError):
            pass
        old |= {p.name for p in out.iterdir() if p.is_file() and _RENDER_FILE.match(p.name)}
        for name in sorted(old):
            p = out / name
            if Path(os.path.realpath(p)) not in keep and p.is_file():
                p.unlink()
        raise_if_interrupted()
        for name in new:
            os.replace(tmp / name, out / name)
        os.replace(info_path, out / "render.json")
        moved = {str(tmp / name): out / name for name in new + ["render.json"]}
        return [moved.get(str(f), Path(f)) for f in files]
    except BaseException:
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# ================================================================== view ===
# `npr-mi view FIT.npz [--dataset DS] [--port 8080]`: a live web viewer (npr_mi.viewer).

@verb
def _add_view(sub):
    sp = sub.add_parser("view", help="a live web viewer of a fitted field: orbit, pick styles, drag parameters")
    sp.add_argument("fit", metavar="FIT.npz", help="fitted field file")
    sp.add_argument("--dataset", default=None, metavar="DATASET", help="dataset folder: its test cameras as views")
    sp.add_argument("--port", type=_nonneg_int("--port"), default=8080, help="port (default %(default)s; 0: any free)")
    sp.add_argument("--host", default="127.0.0.1", help="address to listen on (default %(default)s)")
    sp.add_argument("--max-res", type=_positive_int("--max-res"), default=512,
                    help="longest side of the full-resolution frame in pixels (default %(default)s)")
    sp.add_argument("--out", default="view", metavar="DIR", help="folder of saved PNGs and videos (default %(default)s)")
    sp.set_defaults(func=_cmd_view)


def _cmd_view(args):
    from pathlib import Path

    from npr_mi.utils import check_output

    if not Path(args.fit).is_file():
        raise CLIError(f"FIT {args.fit}: no such file")
    if args.dataset is not None and not Path(args.dataset).is_dir():
        raise CLIError(f"argument --dataset: {args.dataset}: no such dataset folder")
    if args.port > 65535:
        raise CLIError(f"argument --port: must be <= 65535, got {args.port}")
    if args.max_res > MAX_RENDER_RES:
        raise CLIError(f"argument --max-res: at most {MAX_RENDER_RES} pixels, got {args.max_res}")
    check_output(args.out, "--out", [("FIT", args.fit), ("--dataset", args.dataset)], folder=True)
    from npr_mi import viewer

    try:
        viewer.check_port_free(args.host, args.port)
    except OSError as e:
        raise CLIError(f"argument --port: {args.host}:{args.port}: cannot listen ({e.strerror or e})")
    from npr_mi.field.io import load_field

    load_field(args.fit)  # a file that is not a field fails here, naming it
    viewer.serve(args.fit, args.dataset, host=args.host, port=args.port, max_res=args.max_res, out=args.out)
    return 0


# ================================================================= batch ===
# `npr-mi batch JOB.toml [--address ADDR] [--out DIR]`: a job file's units as Ray tasks (npr_mi.batch).

@verb
def _add_batch(sub):
    sp = sub.add_parser("batch", help="run a job file (scenes or datasets x styles x sweeps) as Ray tasks")
    sp.add_argument("job", metavar="JOB.toml", help="job file (schema: the docstring of npr_mi.batch)")
    sp.add_argument("--address", default=None, metavar="ADDR",
                    help="Ray cluster to run on (default: $RAY_ADDRESS, else a new local Ray)")
    sp.add_argument("--out", default=None, metavar="DIR", help="output folder (default: the job's out)")
    sp.set_defaults(func=_cmd_batch)


def _cmd_batch(args):
    from npr_mi.batch import cli_batch

    return cli_batch(args.job, address=args.address, out=args.out)


# ----------------------------------------------------------------- main ---
def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="npr-mi", description=__doc__.splitlines()[0])
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant (default: $NPR_MI_VARIANT or llvm_ad_rgb)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--threads", type=_int_at_least("--threads", 1), default=None, metavar="N",
                   help="CPU worker threads of Dr.Jit (default: one per core); with 1 a fit is "
                        "bit-for-bit reproducible, with more its metrics agree within a tolerance")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    for add in VERBS:
        add(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    global _INTERRUPTED
    from npr_mi.utils import clear_interrupt

    args, _INTERRUPTED = None, False
    clear_interrupt()
    sys.unraisablehook = _quiet_unraisable
    watchdog = _arm_interrupt_watchdog() if argv is None else None  # the command line itself
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if args.quiet:
            os.environ["NPR_MI_QUIET"] = "1"
        import npr_mi

        npr_mi.set_variant(args.variant)
        if args.threads is not None:
            import drjit as dr

            dr.set_thread_count(args.threads)
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return _stop_interrupted()
    except (CLIError, ValueError) as e:
        if _interrupted(e):
            return _stop_interrupted()
        return _fail(str(e) or type(e).__name__)
    except RecursionError:
        return _fail("input nested too deeply to read")
    except MemoryError:
        return _fail("out of memory (try a smaller --res, --spp or fewer views)")
    except Exception as e:
        if _interrupted(e):  # e.g. an ImportError of an extension whose initialisation SIGINT broke
            return _stop_interrupted()
        if not isinstance(e, OSError):
            raise
        # input/output failures (permissions, full disk, vanished files): name the file
        import errno

        what = e.filename if e.filename is not None else ""
        reason = e.strerror or str(e) or type(e).__name__
        if not what and e.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EROFS, errno.EIO):
            what = getattr(args, "output", None) or ""  # a write without a file name: the verb's output
            reason = f"cannot write ({reason})"
        return _fail(f"{what}: {reason}" if what else reason)
    finally:
        if watchdog is not None:
            watchdog()


#: Seconds a Ctrl-C may take to stop the run through Python before the run stops at once.
INTERRUPT_GRACE_S = 5.0


def _arm_interrupt_watchdog():
    """Make Ctrl-C stop the run even when the main thread is stuck in native code.

    Python raises KeyboardInterrupt only once the main thread runs Python again; a native
    call that never returns (a render wound down by Mitsuba's own SIGINT handler can
    hang so) would make Ctrl-C do nothing.  Python's signal handler writes every signal to
    a wake-up pipe; a thread reading it waits :data:`INTERRUPT_GRACE_S` after a SIGINT and,
    if the run is still going, removes this process's temporaries and locks
    (:func:`npr_mi.utils.remove_own_temporaries`), says ``npr-mi: interrupted`` unless the
    run already did, and exits 130.  While armed, SIGINT goes to :func:`_on_sigint`, which
    records the request before it raises KeyboardInterrupt.  Returns the function that
    disarms it (and restores the previous handler).
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        previous = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except (ValueError, OSError):
        os.close(r)
        os.close(w)
        return None
    handler = signal.signal(signal.SIGINT, _on_sigint)
    done = threading.Event()

    def watch():
        from npr_mi.utils import remove_own_temporaries

        with contextlib.closing(open(r, "rb", buffering=0)) as pipe:
            while True:
                try:
                    got = pipe.read(64)
                except OSError:
                    return
                if not got:
                    return  # disarmed
                if signal.SIGINT in got and not done.wait(INTERRUPT_GRACE_S):
                    remove_own_temporaries()
                    if not _INTERRUPTED:
                        os.write(2, INTERRUPTED_LINE.encode())
                    os._exit(130)

    threading.Thread(target=watch, name="npr-mi-interrupt", daemon=True).start()

    def disarm():
        done.set()
        with contextlib.suppress(ValueError, OSError, TypeError):
            signal.signal(signal.SIGINT, handler)
        with contextlib.suppress(ValueError, OSError):
            signal.set_wakeup_fd(previous)
        os.close(w)

    return disarm


def _on_sigint(signum, frame):
    """SIGINT: remember the request (no output is published after it, see
    :func:`npr_mi.utils.raise_if_interrupted`), then raise KeyboardInterrupt as Python does."""
    from npr_mi.utils import request_interrupt

    request_interrupt()
    raise KeyboardInterrupt


def _interrupted(e: BaseException) -> bool:
    """True when a KeyboardInterrupt lies in the cause / context chain of ``e``."""
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


_INTERRUPTED = False
#: What an interrupted run says on stderr (through Python, or from the watchdog).
INTERRUPTED_LINE = "npr-mi: interrupted\n"


def _stop_interrupted() -> int:
    global _INTERRUPTED
    _INTERRUPTED = True  # objects the interrupt left half-built are collected from here on
    sys.stderr.write(INTERRUPTED_LINE)
    sys.stderr.flush()
    return 130


def _quiet_unraisable(unraisable):
    """Errors in destructors after a failed write (a writer closing its file again) or of objects an
    interrupt left half-built (an image writer stopped inside its constructor) are not news.

    A Ctrl-C that lands inside a destructor or a weak-reference callback raises its
    KeyboardInterrupt there, where Python reports it and carries on.  It is recorded instead
    (:func:`npr_mi.utils.request_interrupt`): the run then publishes no output, and the
    interrupt watchdog ends it if it goes on.
    """
    if isinstance(unraisable.exc_value, KeyboardInterrupt):
        from npr_mi.utils import request_interrupt

        request_interrupt()
        return
    if _INTERRUPTED or isinstance(unraisable.exc_value, OSError):
        return
    sys.__unraisablehook__(unraisable)


def _fail(msg: str) -> int:
    lines = [ln for ln in str(msg).splitlines() if ln.strip()]
    print(f"npr-mi: error: {lines[0] if lines else msg}", file=sys.stderr, flush=True)
    return 2


if __name__ == "__main__":
    sys.exit(main())
