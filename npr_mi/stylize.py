"""Rendering a fitted field in a style: views → AOVs → shading → PNG (and EXR for raw AOVs).

``render_fit(fit, style, light, views, res, out)`` is the ``npr-mi render``
verb as a function; :func:`render_views` is the same pipeline for any source
of AOVs (a function ``(camera, names) -> aov dict``), so it runs on synthetic
AOVs as well as on a field.  Each view is drawn by
:class:`npr_mi.frame.FrameRenderer`, as interactive viewers draw theirs.

Styles
------
``rgb``
    The field's fitted appearance (its own forward model and lights), over
    the chosen background.
``albedo``, ``depth``, ``normal``, ``roughness``
    Raw AOVs: an EXR with the raw values (plus ``opacity``) and a PNG
    visualisation: albedo sRGB-encoded, normals as (n + 1)/2, depth mapped
    linearly from the nearest to the farthest covered pixel, roughness as
    grey (data maps are written without a transfer curve), all blended over
    the background by opacity.
``blinn_phong``, ``specular``, ``gooch``, ``toon``
    The AOVs shaded by :func:`npr_mi.shading.field.shade_aovs` (the formulas
    the BSDF plugins use), blended over the background by opacity; PNGs are
    sRGB-encoded.
``lines``
    Silhouette and crease lines alone on the background
    (:func:`npr_mi.edges.draw_lines`); with ``lines=LinesConfig(...)`` the
    shaded styles get the same lines over them (Gooch: dark silhouettes and
    light creases; the others: black lines).

Outputs are ``<style>_<i:03d>.png`` (and ``.exr``) plus ``render.json``
describing how they were made, and with ``video=`` the views as an MP4 or GIF
(:mod:`npr_mi.video`); every file is written atomically.  ``orbit:N`` views
follow the camera path of the dataset's test orbit when a dataset is known.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field as dc_field
from pathlib import Path

import numpy as np

from .shading.formulas import GOOCH_PRESETS, STYLES as SHADED_STYLES, StyleParams, style_of
from .shading.lights import FITTED, fitted_light, parse_light
from .images import write_png  # noqa: F401  (the one PNG writer)
from .utils import atomic_path, progress

from .shading.field import RAW_STYLES, needed_aovs  # noqa: F401  (re-exported)
STYLES = ("rgb",) + RAW_STYLES + tuple(SHADED_STYLES) + ("lines",)

#: Orbit views: distance in units of the box's largest half extent, and horizontal fov (degrees).
ORBIT_DISTANCE = 4.5
ORBIT_FOV_DEG = 45.0


@dataclass
class RenderConfig:
    """How a set of stylised views is made (written to ``render.json``)."""

    style: str = "gooch"
    light: str = "headlight"
    views: str = "orbit:8"
    res: int | None = None
    background: tuple = (1.0, 1.0, 1.0)
    params: dict = dc_field(default_factory=dict)
    spp: int = 1
    lines: dict = dc_field(default_factory=dict)
    video: str | None = None
    fps: float | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["background"] = list(self.background)
        return d


# ------------------------------------------------------------- arguments ---

def parse_views(spec: str) -> tuple[str, int | None]:
    """``'test'`` → ``('test', None)``; ``'orbit:N'`` → ``('orbit', N)`` (N >= 1)."""
    if not isinstance(spec, str):
        raise ValueError(f"views: expected 'test' or 'orbit:N', got {spec!r}")
    s = spec.strip().lower()
    if s == "test":
        return "test", None
    kind, _, n = s.partition(":")
    if kind == "orbit":
        try:
            count = int(n)
        except ValueError:
            raise ValueError(f"views: expected orbit:N with an integer N, got {spec!r}") from None
        if count < 1:
            raise ValueError(f"views: orbit:N needs N >= 1, got {spec!r}")
        return "orbit", count
    raise ValueError(f"views: expected 'test' or 'orbit:N', got {spec!r}")


def parse_background(spec) -> tuple:
    """Three finite numbers from ``'r,g,b'``, a single grey ``'g'`` or a sequence."""
    if isinstance(spec, str):
        parts = [p for p in spec.replace(" ", "").split(",") if p]
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"background: expected r,g,b numbers, got {spec!r}") from None
    else:
        vals = [float(x) for x in np.asarray(spec, dtype=np.float64).reshape(-1)]
    if len(vals) == 1:
        vals = vals * 3
    if len(vals) != 3 or not all(np.isfinite(vals)):
        raise ValueError(f"background: expected three finite numbers, got {spec!r}")
    return tuple(vals)


def style_params(style: str, overrides: dict | None = None):
    """The parameter dataclass of a shading style with ``overrides`` (``{'shininess': '64'}``).

    The boundary where a style name and its text parameters become the typed
    object that is passed on to :func:`render_fit`, :func:`render_views` and
    :func:`npr_mi.shading.field.shade_aovs`.  ``preset`` picks a Gooch
    preset; toon's ``thresholds``/``levels`` take comma-separated numbers.
    Unknown names raise ``ValueError`` naming them.
    """
    params = style_of(style)
    name = params.style
    overrides = dict(overrides or {})
    if name == "gooch" and "preset" in overrides:
        preset = overrides.pop("preset")
        if preset not in GOOCH_PRESETS:
            raise ValueError(f"param preset: unknown Gooch preset {preset!r} "
                             f"(expected one of {', '.join(GOOCH_PRESETS)})")
        params = GOOCH_PRESETS[preset]
    known = set(asdict(params))
    kw = {}
    for k, v in overrides.items():
        if k not in known:
            raise ValueError(f"param {k}: not a parameter of style {name} "
                             f"(have {', '.join(sorted(known))})")
        if isinstance(getattr(params, k), tuple):
            kw[k] = tuple(float(x) for x in str(v).replace(",", " ").split()) if isinstance(v, str) else tuple(v)
        else:
            try:
                kw[k] = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"param {k}: expected a number, got {v!r}") from None
    try:
        return type(params)(**{**asdict(params), **kw})
    except ValueError as e:
        raise ValueError(f"param {e}") from None




# ------------------------------------------------------------- pictures ---

def aov_picture(aovs: dict, name: str, background=(1.0, 1.0, 1.0)) -> np.ndarray:
    """A display image (H, W, 3) in [0, 1] of a raw AOV, blended over ``background`` by opacity.

    ``albedo`` stays linear RGB (sRGB-encode it when writing); ``normal`` maps
    to (n + 1)/2, ``depth`` linearly from the nearest to the farthest covered
    pixel, ``roughness`` to grey.
    """
    if name not in RAW_STYLES:
        raise ValueError(f"name: expected one of {', '.join(RAW_STYLES)}, got {name!r}")
    if name not in aovs or "opacity" not in aovs:
        raise ValueError(f"aovs: need {name!r} and 'opacity' (have {', '.join(sorted(aovs))})")
    a = np.clip(np.nan_to_num(np.asarray(aovs["opacity"], np.float32)), 0.0, 1.0)[..., None]
    v = np.nan_to_num(np.asarray(aovs[name], np.float32))
    if name == "albedo":
        img = np.clip(v, 0.0, 1.0)
    elif name == "normal":
        img = np.clip(0.5 * (v + 1.0), 0.0, 1.0)
    elif name == "depth":
        cov = a[..., 0] > 0.5
        if np.any(cov):
            lo, hi = float(v[cov].min()), float(v[cov].max())
            img = np.clip((v - lo) / max(hi - lo, 1e-8), 0.0, 1.0)
        else:
            img = np.zeros_like(v)
        img = np.repeat(img[..., None], 3, -1)
    else:
        img = np.repeat(np.clip(v, 0.0, 1.0)[..., None], 3, -1)
    bg = np.asarray(background, np.float32).reshape(1, 1, 3)
    return (a * img + (1.0 - a) * bg).astype(np.float32)


# -------------------------------------------------------------- pipeline ---

def render_views(aov_fn, cameras, style: str, out_dir, light=None, background=(1.0, 1.0, 1.0),
                 params=None, rgb_fn=None, has_roughness: bool = True,
                 config: RenderConfig | None = None, lines=None, field=None) -> list[Path]:
    """Render ``cameras`` in ``style`` and write the pictures to ``out_dir``.

    Parameters
    ----------
    aov_fn : callable
        ``aov_fn(camera, names) -> dict`` of AOV arrays (see
        :func:`npr_mi.shading.field.shade_aovs`) for the names asked for.
    cameras : list of Camera
    style : str
        One of :data:`STYLES`.
    out_dir : path
        Created if needed.
    light : Light, str or None
        For the shading styles (default: the headlight).
    background : (3,) float
        Linear RGB behind the object.
    params : parameter dataclass, optional
        The shading style's parameters (:func:`style_params`; default: the
        style's defaults).
    rgb_fn : callable, optional
        ``rgb_fn(camera) -> (rgb over background, opacity)`` for ``style='rgb'``.
    has_roughness : bool
        Ask ``aov_fn`` for roughness (for the specular terms).
    config : RenderConfig, optional
        Written to ``render.json``.
    lines : npr_mi.edges.LinesConfig, optional
        Lines drawn over the shaded styles (and alone by ``style='lines'``).
    field : Field, optional
        The field, for the scan line detectors.

    Returns
    -------
    list of Path
        The files written (PNG per view, EXR per view for raw AOVs, render.json).
    """
    if style not in STYLES:
        raise ValueError(f"style: expected one of {', '.join(STYLES)}, got {style!r}")
    if len(cameras) < 1:
        raise ValueError("views: no cameras to render")
    light = parse_light(light)
    bg = parse_background(background)
    if style in SHADED_STYLES:
        params = style_of(params if params is not None else style)
        if params.style != style:
            raise ValueError(f"params: {type(params).__name__} does not belong to style {style!r}")
    if style == "rgb" and rgb_fn is None:
        raise ValueError("style: 'rgb' needs the field's own forward model (rgb_fn)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from .edges import LinesConfig

    lines = (lines if lines is not None else LinesConfig()).validate()
    if lines.active and style not in tuple(SHADED_STYLES) + ("lines",):
        raise ValueError(f"edges/creases: lines are drawn on the shaded styles and 'lines', not {style!r}")
    from .frame import FrameRenderer, srgb_encoded

    frames = FrameRenderer(field, bg, aov_fn=aov_fn, rgb_fn=rgb_fn, has_roughness=has_roughness)
    written = []
    for i, cam in enumerate(progress(cameras, desc=f"render {style}", unit="view")):
        stem = out / f"{style}_{i:03d}"
        fr = frames.frame(cam, style, params if style in SHADED_STYLES else None, lines, light)
        if style in RAW_STYLES:
            from .data.exr import write_exr

            written.append(write_exr(stem.with_suffix(".exr"), {style: fr.aovs[style], "opacity": fr.aovs["opacity"]}))
        written.append(write_png(stem.with_suffix(".png"), fr.image, srgb=srgb_encoded(style)))
    cfg = config or RenderConfig(style=style, light=light.spec(), views=f"cameras:{len(cameras)}",
                                 background=bg)
    info = cfg.to_dict()
    if style in SHADED_STYLES:
        info["params"] = params.to_dict()
    with atomic_path(out / "render.json") as tmp:
        tmp.write_text(json.dumps(info, indent=2) + "\n")
    written.append(out / "render.json")
    return written


def orbit_views(field, n: int, res: int) -> list:
    """``n`` orbit cameras around the field's box (distance 4.5 half extents, fov 45°)."""
    from .data.cameras import orbit_cameras

    centre = 0.5 * (np.asarray(field.bbox_min) + np.asarray(field.bbox_max))
    half = 0.5 * float(np.max(np.asarray(field.bbox_max) - np.asarray(field.bbox_min)))
    return orbit_cameras(n, ORBIT_DISTANCE * half, np.radians(ORBIT_FOV_DEG), res, target=centre)


def dataset_orbit(dataset, n: int, res: int | None = None) -> list | None:
    """``n`` cameras on the camera path of a dataset's test orbit, or None when it has none.

    The path is the one :meth:`npr_mi.data.dataset.DatasetConfig.cameras` made
    the test views with (radius, field of view and elevation from the
    dataset's ``meta.json`` settings): with ``n`` equal to the number of test
    views and the dataset's resolution, these are the test cameras
    themselves.  ``res`` defaults to the dataset's resolution.  A folder
    without npr-mi settings (a plain NeRF dataset) gives None.
    """
    from dataclasses import fields as dc_fields

    from .data.dataset import DatasetConfig

    if int(n) < 1:
        raise ValueError(f"views: orbit:N needs N >= 1, got {n}")
    p = Path(dataset) / "meta.json"
    try:
        meta = json.loads(p.read_text())
        settings, bbox = (meta.get("settings"), meta.get("bbox")) if isinstance(meta, dict) else (None, None)
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        raise ValueError(f"{p}: not a readable dataset description ({e})") from None
    if not isinstance(settings, dict):
        return None
    names = {f.name for f in dc_fields(DatasetConfig)}
    try:
        cfg = DatasetConfig(**{k: v for k, v in settings.items() if k in names})
        framing = meta.get("framing")
        if cfg.radius is None and isinstance(framing, dict):  # framed by fill: the distance it chose
            cfg.radius = float(framing.get("radius"))
        cfg.test_views = int(n)
        if res is not None:
            cfg.res = int(res)
        return cfg.validate().cameras("test", bbox=bbox)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{p}: settings: {e}") from None


def dataset_views(dataset, res: int | None) -> list:
    """The test cameras of a dataset folder (optionally at another width ``res``)."""
    from .data.dataset import load_dataset

    cams = load_dataset(dataset, "test", gt=False, require_masks=False).cameras  # only the cameras
    return [c.with_resolution(res) if res else c for c in cams]


def render_fit(fit_path, style: str = "gooch", out_dir="render", light=None, views: str = "orbit:8",
               res: int | None = None, background=(1.0, 1.0, 1.0), params: dict | None = None,
               dataset=None, spp: int = 1, lines=None, video=None, fps: float | None = None) -> list[Path]:
    """Render a fitted field file in a style (the ``npr-mi render`` verb).

    Parameters
    ----------
    fit_path : path
        A field file written by ``npr-mi fit`` (``fit.npz``).
    style : str
        One of :data:`STYLES`.
    out_dir : path
        Output folder.
    light : str, optional
        ``point:x,y,z``, ``dir:x,y,z``, ``headlight`` (default) or ``fitted``: the
        direction of the sun the fit estimated with hidden lights
        (:func:`npr_mi.shading.lights.fitted_light`; a ``ValueError`` for a field
        without fitted lights).
    views : str
        ``orbit:N`` or ``test`` (the test cameras of ``dataset``, or of the
        dataset named in the fit's meta as ``dataset``).  ``orbit:N`` follows
        the camera path of the dataset's test orbit when there is a dataset
        (:func:`dataset_orbit`), else N views around the field's box
        (:func:`orbit_views`).
    res : int, optional
        Image width (and height for orbits); default: the dataset's size, or
        256 for orbits around the box.
    background : (3,) float or str
        Linear RGB behind the object.
    params : parameter dataclass or dict, optional
        The shading style's parameters: the object :func:`style_params`
        made, or a dict of overrides for it.
    dataset : path, optional
        Dataset folder for ``views='test'``.
    spp : int
        Rays per pixel of the AOV renderer.
    lines : npr_mi.edges.LinesConfig, optional
        Silhouette / crease lines (``--edges``, ``--creases``, ``--line-weight``, ``--line-style``).
    video : path, optional
        Also write the views, in order, as a video (``.mp4`` or ``.gif``,
        :func:`npr_mi.video.write_video`); its path ends the returned list.
    fps : float, optional
        Frames per second of the video (default :data:`npr_mi.video.DEFAULT_FPS`).
    """
    from .field.io import load_field
    from .field.march import render_aovs
    from .video import DEFAULT_FPS, check_video_path

    if style not in STYLES:
        raise ValueError(f"style: expected one of {', '.join(STYLES)}, got {style!r}")
    if res is not None and int(res) < 1:
        raise ValueError(f"res: must be >= 1, got {res}")
    kind, n = parse_views(views)
    use_fitted = isinstance(light, str) and light.strip().lower() == FITTED
    light = None if use_fitted else parse_light(light)
    bg = parse_background(background)
    if params and style not in SHADED_STYLES:
        raise ValueError(f"param: style {style!r} takes no parameters")
    if isinstance(params, StyleParams):
        sp = params
        if sp.style != style:
            raise ValueError(f"params: {type(sp).__name__} does not belong to style {style!r}")
    else:
        sp = style_params(style, params) if style in SHADED_STYLES else None
    if video is not None:
        video = check_video_path(video)
        fps = DEFAULT_FPS if fps is None else float(fps)
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps: must be a finite number > 0, got {fps}")
    field = load_field(fit_path)
    if use_fitted:
        light = fitted_light(field.meta)
    if kind == "orbit":
        ds = dataset or (field.meta or {}).get("dataset")
        cams = dataset_orbit(ds, n, res) if ds else None
        if cams is None:
            cams = orbit_views(field, n, int(res or 256))
    else:
        ds = dataset or (field.meta or {}).get("dataset")
        if not ds:
            raise ValueError("views: 'test' needs --dataset DIR (the fit file does not name its dataset)")
        cams = dataset_views(ds, res)
    has_rough = field.roughness is not None

    def aov_fn(cam, names):
        return render_aovs(field, cam, aovs=names, spp=spp)

    rgb_fn = None
    if style == "rgb":
        from .field.shading_model import ShadingModel, render_rgb

        if "fit_config" not in (field.meta or {}):
            raise ValueError(f"style: 'rgb' needs a field written by npr-mi fit (its appearance model); "
                             f"{fit_path} has none")

        model = ShadingModel.from_field(field)
        bg_model = np.asarray(model.background, np.float32)

        def rgb_fn(cam):
            rgb, alpha = render_rgb(model, cam)
            return rgb + (1.0 - alpha[..., None]) * (np.asarray(bg, np.float32) - bg_model), alpha

    cfg = RenderConfig(style=style, light=light.spec(), views=views, res=res, background=bg,
                       params=sp.to_dict() if sp is not None else {}, spp=spp,
                       lines=lines.to_dict() if lines is not None else {},
                       video=str(video) if video is not None else None, fps=fps)
    files = render_views(aov_fn, cams, style, out_dir, light=light, background=bg, params=sp, lines=lines,
                         field=field, rgb_fn=rgb_fn, has_roughness=has_rough, config=cfg)
    if video is not None:
        from .video import write_video

        files.append(write_video(video, [f for f in files if Path(f).suffix == ".png"], fps=fps))
    return files
