"""The main job, end to end: scene → dataset → fit → eval → every style on the test orbit → summary.

:func:`run_demo` is what ``npr-mi demo`` (and ``make demo``) runs.  Every
stage is reused when its inputs are unchanged (content keys, see
:mod:`npr_mi.pipeline`): a second run with the same scene and preset only
checks keys, and a changed scene or preset re-renders / refits what depends
on it.

Outputs under ``out``::

    dataset/ dataset.key.json      the rendered dataset (npr_mi.data.dataset)
    dataset_sheet.png              RGB, albedo, depth, normal, roughness, GT lines of a few views
    fit.npz fit.key.json           the fitted field
    eval.json                      npr-mi eval on the test views
    render/<style>/                the test orbit in each style (PNG + render.json)
    orbit.mp4                      the Gooch orbit with lines, as a video
    summary.png                    ground truth beside ours for each AOV and style, with the metrics
    demo.key.json                  key of eval + renders + summary
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .utils import atomic_path, finite_json, write_json

#: Styles of the demo: (folder, style, lines) — lines are (edges, creases).
DEMO_STYLES = (
    ("blinn_phong", "blinn_phong", ("none", "none")),
    ("gooch_lines", "gooch", ("scan-opacity", "volume")),
    ("toon_lines", "toon", ("scan-opacity", "none")),
    ("lines", "lines", ("scan-opacity", "volume")),
)
DEMO_KEY = "demo.key.json"


@dataclass
class DemoConfig:
    """Settings of the demo beyond the dataset's (serialised into ``demo.key.json``)."""

    preset: str = "default"
    seed: int = 0
    video: str = "orbit.mp4"
    fps: float = 12.0
    line_weight: tuple = (2.0, 1.0)


def light_spec(lights) -> str:
    """The dataset's first directional or point light as an ``npr-mi render --light`` spec (else headlight)."""
    for l in lights or []:
        if l.get("type") == "directional":
            return "dir:" + ",".join(f"{v:.6g}" for v in l["direction"])
        if l.get("type") == "point":
            return "point:" + ",".join(f"{v:.6g}" for v in l["position"])
    return "headlight"


#: Camera distance of the demo's datasets in half-extents of the scene box: the
#: fixed framing the shipped scenes' benchmark numbers are measured with (the
#: object covers 45-60 % of the pictures), so that they compare across versions.
#: ``npr-mi dataset`` frames by ``fill`` instead.
DEMO_RADIUS = 4.5


def _key(fit_key: str, cfg: DemoConfig) -> str:
    rec = {"fit": fit_key, "demo": asdict(cfg), "styles": DEMO_STYLES}
    return hashlib.sha256(json.dumps(rec, sort_keys=True, default=list).encode()).hexdigest()


def _outputs(out: Path, cfg: DemoConfig) -> list[Path]:
    return [out / "eval.json", out / "summary.png", out / cfg.video] + [
        out / "render" / name / "render.json" for name, _, _ in DEMO_STYLES]


def run_demo(out="out/demo", scene=None, settings=None, config: DemoConfig | None = None,
             fit_config=None, log=print) -> dict:
    """Run the whole demo into ``out``; returns the eval report plus timings and reuse flags.

    Parameters
    ----------
    out : path
        Output folder (layout in the module docstring).
    scene : path, optional
        Mitsuba XML scene; default ``scenes/spot.xml``.
    settings : DatasetConfig, optional
        Dataset settings (default: :class:`~npr_mi.data.dataset.DatasetConfig` with
        the cameras at :data:`DEMO_RADIUS`).
    config : DemoConfig, optional
        Preset, seed, video and line settings.
    fit_config : FitConfig, optional
        Overrides the preset's fit configuration (e.g. fewer iterations).
    log : callable
        Receives one line per stage.
    """
    from .data.dataset import default_scene, load_dataset
    from .data.sheet import dataset_sheet
    from .edges import LinesConfig
    from .eval import evaluate
    from .field.io import load_field
    from .pipeline import ensure_dataset, ensure_fit
    from .stylize import render_fit

    cfg = config or DemoConfig()
    out = Path(out)
    scene = Path(scene) if scene else default_scene()
    times = {}
    t0 = time.perf_counter()
    if settings is None:
        from .data.dataset import DatasetConfig

        settings = DatasetConfig(radius=DEMO_RADIUS)
    ds = ensure_dataset(scene, out, settings)
    times["dataset_s"] = time.perf_counter() - t0
    log(("reused " if ds.reused else "wrote ") + str(ds.path))
    sheet = out / "dataset_sheet.png"
    if not ds.reused or not sheet.is_file():
        dataset_sheet([load_dataset(ds.path, "train"), load_dataset(ds.path, "test")], sheet,
                      views_per_split=2, title=f"{scene.stem}: ground truth")
    t0 = time.perf_counter()
    ft = ensure_fit(ds.path, cfg.preset, out, config=fit_config, seed=cfg.seed)
    times["fit_s"] = time.perf_counter() - t0
    log(("reused " if ft.reused else "wrote ") + str(ft.path))

    key = _key(ft.key, cfg)
    key_file = out / DEMO_KEY
    try:
        same = json.loads(key_file.read_text()).get("key") == key
    except (OSError, ValueError):
        same = False
    if same and all(p.is_file() for p in _outputs(out, cfg)):
        report = json.loads((out / "eval.json").read_text())
        log(f"reused {out / 'summary.png'} (same fit and demo settings)")
        return {**report, "reused": True, "timings": times}

    test = load_dataset(ds.path, "test")
    field = load_field(ft.path)
    t0 = time.perf_counter()
    report = evaluate(field, test)
    times["eval_s"] = time.perf_counter() - t0
    report, _ = finite_json(report)  # strict JSON: a metric without data is null, never NaN
    write_json(out / "eval.json", report)
    log(f"wrote {out / 'eval.json'}")

    light = light_spec(test.lights)
    renders = {}
    t0 = time.perf_counter()
    for name, style, (edges, creases) in DEMO_STYLES:
        lines = LinesConfig(edges=edges, creases=creases, line_weight=cfg.line_weight).validate()
        video = out / cfg.video if name == "gooch_lines" else None
        files = render_fit(ft.path, style=style, out_dir=out / "render" / name, light=light,
                           views="test", dataset=ds.path, lines=lines if lines.active else None,
                           video=video, fps=cfg.fps)
        renders[name] = [f for f in files if Path(f).suffix == ".png"]
    times["render_s"] = time.perf_counter() - t0
    log(f"wrote {out / 'render'} and {out / cfg.video}")
    summary_sheet(test, field, renders, report, out / "summary.png", title=f"{scene.stem} — npr-mi demo")
    log(f"wrote {out / 'summary.png'}")
    with atomic_path(key_file) as tmp:
        tmp.write_text(json.dumps({"key": key, "fit": ft.key, "dataset": ds.key}, indent=2, allow_nan=False))
    return {**report, "reused": False, "timings": times}


# ------------------------------------------------------------------ summary ---
SUMMARY_METRICS = (("psnr", "PSNR (dB)"), ("psnr_fg", "PSNR fg (dB)"), ("albedo_psnr", "albedo PSNR (dB)"),
                   ("normal_mae_deg", "normal MAE (°)"), ("depth_rel_err", "depth rel. err"),
                   ("mask_iou", "mask IoU"), ("fit_seconds", "fit (s)"), ("render_ms_per_frame", "AOVs (ms/frame)"))


def _srgb(x):
    from .images import encode_srgb

    return encode_srgb(x)


def _depth_vis(depth, mask):
    out = np.ones(depth.shape + (3,), np.float32)
    m = mask > 0.5
    if m.any():
        lo, hi = np.percentile(depth[m], [1, 99])
        v = np.clip((depth - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
        out[m] = (1.0 - 0.85 * v[m])[:, None]
    return out


def _normal_vis(normal, mask):
    out = np.ones(normal.shape, np.float32)
    m = mask > 0.5
    out[m] = 0.5 * (normal[m] + 1.0)
    return out


def _lines_vis(*maps):
    on = np.zeros(maps[0].shape, bool)
    for m in maps:
        on |= np.asarray(m) > 0.5
    return np.repeat(np.where(on, 0.0, 1.0)[..., None], 3, axis=-1)


def summary_sheet(test, field, renders: dict, report: dict, path, view: int = 0, title: str = "") -> Path:
    """Contact sheet: ground truth beside ours (RGB, albedo, depth, normal, lines), the styles, the metrics."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .images import read_png
    from .field.shading_model import ShadingModel, render_rgb
    from .field.march import render_aovs

    cam = test.cameras[view]
    gt = test.gt[view]
    img = test.images[view]
    mask = gt["mask"]
    gt_rgb = img[..., :3] * img[..., 3:] + (1.0 - img[..., 3:])  # over white
    aovs = render_aovs(field, cam, aovs=("albedo", "depth", "normal", "opacity"))
    op = aovs["opacity"][..., None]
    model = ShadingModel.from_field(field, test.lights)
    rgb, alpha = render_rgb(model, cam)
    bg = np.asarray(model.background, np.float32)
    ours_rgb = rgb + (1.0 - alpha[..., None]) * (1.0 - bg)
    line_png = read_png(renders["lines"][view])
    rows = [
        ("ground truth", [_srgb(gt_rgb), _srgb(gt["albedo"] * mask[..., None] + (1 - mask[..., None])),
                          _depth_vis(gt["depth"], mask), _normal_vis(gt["normal"], mask),
                          _lines_vis(gt["silhouette"], gt["crease"], gt["border"])]),
        ("ours", [_srgb(ours_rgb), _srgb(aovs["albedo"] * op + (1 - op)),
                  _depth_vis(aovs["depth"], aovs["opacity"]), _normal_vis(aovs["normal"], aovs["opacity"]),
                  line_png[..., :3]]),
    ]
    cols = ["RGB", "albedo", "depth", "normal", "lines"]
    styles = [(n, read_png(renders[n][view])[..., :3]) for n in renders]
    ncol = max(len(cols), len(styles))
    fig, axes = plt.subplots(3, ncol + 1, figsize=(2.4 * (ncol + 1), 7.6),
                             gridspec_kw={"width_ratios": [1] * ncol + [1.5]})
    for r, (label, ims) in enumerate(rows):
        for c in range(ncol):
            ax = axes[r, c]
            ax.axis("off")
            if c < len(ims):
                ax.imshow(np.clip(ims[c], 0, 1))
                ax.set_title(f"{cols[c]} — {label}", fontsize=8)
    for c in range(ncol):
        ax = axes[2, c]
        ax.axis("off")
        if c < len(styles):
            ax.imshow(np.clip(styles[c][1], 0, 1))
            ax.set_title(styles[c][0].replace("_", " + "), fontsize=8)
    for r in range(3):
        axes[r, ncol].axis("off")
    table = [[label, _fmt(report.get(k))] for k, label in SUMMARY_METRICS]
    t = axes[0, ncol].table(cellText=table, colLabels=["metric (test views)", "value"], loc="upper center",
                            cellLoc="left")
    t.auto_set_font_size(False)
    t.set_fontsize(8)
    t.scale(1.0, 1.3)
    axes[1, ncol].text(0.0, 0.9, "\n".join(_settings_lines(report)), fontsize=7, va="top", family="monospace")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def _fmt(v):
    if v is None:
        return "—"
    if isinstance(v, (int, float)):
        return f"{v:.4g}"
    return str(v)


def _settings_lines(report: dict) -> list[str]:
    from .cli import stage_name

    lines = []
    for k in ("split", "views", "resolution"):
        if k in report:
            v = report[k]
            lines.append(f"{k}: {'x'.join(map(str, v)) if isinstance(v, (list, tuple)) else v}")
    for s in report.get("fit_stats") or []:
        lines.append(f"fit {stage_name(s)}: {s['iterations']} it, {s['seconds']:.0f} s")
    return lines or ["settings: see eval.json"]
