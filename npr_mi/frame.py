"""One stylised frame of a field: AOVs → shading → lines, the picture ``npr-mi render`` writes.

:class:`FrameRenderer` holds a field (or any source of AOVs) and makes the linear-RGB frame of
one camera in one style; the ``render`` verb (:func:`npr_mi.stylize.render_views`) and
interactive viewers both draw through it, so their pixels agree.  It keeps what does not change
from frame to frame: the fitted appearance model of ``style='rgb'``, the AOV march of its field
as a frozen kernel (:func:`drjit.freeze`: a new view replays it without tracing; the values are
those of :func:`npr_mi.field.march.render_aovs`), and, through the detectors, the scan's
occupied box and blocks and the crease kernels.  Every kernel takes the camera, the style
parameters and the light as opaque values, so a new camera or a new parameter compiles nothing.
Measured in ``benchmarks/frame.py``.

Example
-------
>>> fr = FrameRenderer(field)                                          # doctest: +SKIP
>>> img = fr.render(cam, "gooch", lines=LinesConfig(edges="scan-opacity", creases="volume"))
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

__all__ = ["Frame", "FrameRenderer", "srgb_encoded"]


def srgb_encoded(style: str) -> bool:
    """Whether a frame of ``style`` is colour (sRGB-encode it for display) rather than a data map."""
    from .shading.field import RAW_STYLES

    return style not in RAW_STYLES or style == "albedo"


@dataclass
class Frame:
    """A frame and what it was made from.

    Attributes
    ----------
    image : (H, W, 3) float32
        Linear RGB (raw data styles: their display values, see :func:`srgb_encoded`).
    aovs : dict
        The AOV maps the frame read ((H, W) / (H, W, 3) float32; empty for ``rgb``).
    style : str
        The style drawn.
    """

    image: np.ndarray
    aovs: dict
    style: str


def _camera_inputs(camera) -> tuple:
    """A camera as Dr.Jit inputs of a frozen kernel: origin, axes, intrinsics (evaluated, width 1)."""
    import drjit as dr
    import mitsuba as mi

    op = lambda x: dr.opaque(mi.Float, float(x))  # noqa: E731
    R, c = camera.c2w[:3, :3], camera.origin
    return (mi.Point3f(op(c[0]), op(c[1]), op(c[2])),
            mi.Vector3f(op(R[0, 0]), op(R[1, 0]), op(R[2, 0])), mi.Vector3f(op(R[0, 1]), op(R[1, 1]), op(R[2, 1])),
            mi.Vector3f(op(R[0, 2]), op(R[1, 2]), op(R[2, 2])),
            op(camera.cx), op(camera.cy), op(1.0 / camera.focal), op(1.0 / camera.fy),
            dr.opaque(mi.UInt32, camera.width))


_FROZEN_AOVS: dict = {}
#: Frames are made one at a time (the frozen kernels they replay are shared), from any thread.
_LOCK = threading.RLock()


def _frozen_aovs(field, names, step=None):
    """``camera -> tuple of flat AOV channels`` of ``field`` (render_aovs at spp 1, march step
    ``step``) as a frozen kernel."""
    import drjit as dr
    import mitsuba as mi

    from .field.march import AOV_CHANNELS, march, pinhole_ray, resolve
    from .jit import Frozen

    texs = field.textures()
    occ = field.occupancy_array()
    key = (mi.variant(), id(field), names, step) + tuple(id(x) for x in texs) + (id(occ),)
    hit = _FROZEN_AOVS.get(key)
    if hit is None:
        def fn(cam, idx, texs, occ):  # the field's textures and occupancy are inputs (their data is read)
            org, right, up, back, cx, cy, ifx, ify, w = cam
            row = idx // w
            o, d = pinhole_ray(org, right, up, back, cx, cy, ifx, ify, idx - row * w, row)
            vals = resolve(march(field, o, d, names, step=step), d, names)
            return tuple(c for a in names for c in ((vals[a],) if len(AOV_CHANNELS[a]) == 1
                                                       else (vals[a][0], vals[a][1], vals[a][2])))

        while len(_FROZEN_AOVS) >= 4:
            _FROZEN_AOVS.pop(next(iter(_FROZEN_AOVS)))
        hit = _FROZEN_AOVS[key] = (Frozen(fn), texs, occ)
    frozen = hit[0]

    def run(camera):
        cam = _camera_inputs(camera)
        idx = dr.arange(mi.UInt32, camera.width * camera.height)
        return frozen(cam, idx, texs, occ)

    return run


class FrameRenderer:
    """Stylised frames of one field.

    Parameters
    ----------
    field : npr_mi.field.Field or None
        The field (needed by the scan and volume-crease detectors, and to render AOVs when
        ``aov_fn`` is not given).
    background : (3,) float or str
        Linear RGB behind the object.
    aov_fn : callable, optional
        ``aov_fn(camera, names) -> dict`` of AOV arrays; default
        :func:`npr_mi.field.march.render_aovs` of ``field`` with ``spp``.
    rgb_fn : callable, optional
        ``rgb_fn(camera) -> (rgb over the background, opacity)`` for ``style='rgb'``; default the
        field's fitted appearance model (fields written by ``npr-mi fit``).
    spp : int
        Rays per pixel of the default AOV renderer.
    has_roughness : bool, optional
        Ask for roughness (the specular terms); default: whether the field has a roughness grid.
    step : float, optional
        Longest segment of the default AOV renderer's march, in world units (default: half the
        smallest voxel side, :func:`npr_mi.field.march.default_step`).  A viewer may take one
        voxel: on spot's fit about a third less march time, with depths 0.04 % of the box's
        diagonal apart (99th percentile) and normals 0.15° apart on average
        (``benchmarks/frame.py``'s live path).
    """

    def __init__(self, field=None, background=(1.0, 1.0, 1.0), aov_fn=None, rgb_fn=None, spp: int = 1,
                 has_roughness: bool | None = None, step: float | None = None):
        from .stylize import parse_background

        if field is None and aov_fn is None:
            raise ValueError("field: give a field or an aov_fn")
        if isinstance(spp, bool) or int(spp) != spp or spp < 1:
            raise ValueError(f"spp: must be an integer >= 1, got {spp}")
        if step is not None:
            if field is None:
                raise ValueError("step: the march step needs a field (an aov_fn renders its own AOVs)")
            from .field.march import check_step

            step = check_step(field, step)
        self.field = field
        self.background = parse_background(background)
        self.spp = int(spp)
        self.step = step
        self._aov_fn = aov_fn
        self._rgb_fn = rgb_fn
        self._model = None
        if has_roughness is None:
            has_roughness = field is None or getattr(field, "roughness", None) is not None
        self.has_roughness = bool(has_roughness)

    # ---------------------------------------------------------------- sources ---
    def aovs(self, camera, names) -> dict:
        """The AOV maps ``names`` of ``camera`` (numpy, (H, W) or (H, W, 3) float32)."""
        names = tuple(names)
        if not names:
            return {}
        if self._aov_fn is not None:
            return self._aov_fn(camera, names)
        from .field.march import AOV_CHANNELS, parse_aovs, render_aovs

        if self.spp != 1:
            return render_aovs(self.field, camera, aovs=names, spp=self.spp, step=self.step)
        names = parse_aovs(names)
        vals = _frozen_aovs(self.field, names, self.step)(camera)
        h, w = camera.height, camera.width
        out, i = {}, 0
        for a in names:  # the read-back of render_aovs: one flat channel at a time
            k = len(AOV_CHANNELS[a])
            ch = [np.asarray(vals[i + j].numpy(), dtype=np.float32) for j in range(k)]
            out[a] = ch[0].reshape(h, w) if k == 1 else np.stack(ch, axis=-1).reshape(h, w, 3)
            i += k
        return out

    def _rgb(self, camera):
        if self._rgb_fn is not None:
            return self._rgb_fn(camera)
        if self.field is None or "fit_config" not in (self.field.meta or {}):
            raise ValueError("style: 'rgb' needs a field written by npr-mi fit (its appearance model)")
        from .field.shading_model import ShadingModel, render_rgb

        if self._model is None:
            self._model = ShadingModel.from_field(self.field)
        rgb, alpha = render_rgb(self._model, camera)
        bg_model = np.asarray(self._model.background, np.float32)
        return rgb + (1.0 - alpha[..., None]) * (np.asarray(self.background, np.float32) - bg_model), alpha

    # ---------------------------------------------------------------- frames ---
    def _light(self, light):
        from .shading.lights import FITTED, fitted_light, parse_light

        if isinstance(light, str) and light.strip().lower() == FITTED:
            if self.field is None:
                raise ValueError("light: 'fitted' needs a field")
            return fitted_light(self.field.meta)
        return parse_light(light)

    def _params(self, style, params):
        from .shading.formulas import StyleParams, style_of
        from .stylize import style_params

        if params is None:
            return style_of(style)
        if isinstance(params, dict):
            return style_params(style, params)
        if not isinstance(params, StyleParams):
            raise ValueError(f"params: expected a style parameter object or a dict, got {type(params).__name__}")
        p = style_of(params)
        if p.style != style:
            raise ValueError(f"params: {type(p).__name__} does not belong to style {style!r}")
        return p

    def frame(self, camera, style: str, params=None, lines=None, light=None, res=None) -> Frame:
        """The frame of ``camera`` in ``style`` with the AOVs it was made from (see :meth:`render`).

        Safe to call from several threads (frames are made one at a time).
        """
        with _LOCK:
            return self._frame(camera, style, params, lines, light, res)

    def _frame(self, camera, style, params, lines, light, res) -> Frame:
        from .edges import LinesConfig, draw_lines
        from .shading.field import RAW_STYLES, needed_aovs, shade_aovs
        from .shading.formulas import STYLES as SHADED
        from .stylize import STYLES, aov_picture

        if style not in STYLES:
            raise ValueError(f"style: expected one of {', '.join(STYLES)}, got {style!r}")
        if not hasattr(camera, "pixel_directions"):
            raise ValueError(f"camera: expected an npr_mi.data.cameras.Camera, got {type(camera).__name__}")
        if res is not None:
            if isinstance(res, bool) or int(res) != res or int(res) < 1:
                raise ValueError(f"res: must be an integer >= 1, got {res!r}")
            camera = camera.with_resolution(int(res))
        lt = self._light(light)
        shaded = style in SHADED
        if params is not None and not shaded:
            raise ValueError(f"params: style {style!r} takes no parameters")
        sp = self._params(style, params) if shaded else None
        lines = (lines if lines is not None else LinesConfig()).validate()
        if lines.active and not (shaded or style == "lines"):
            raise ValueError(f"edges/creases: lines are drawn on the shaded styles and 'lines', not {style!r}")
        bg = self.background
        if style == "rgb":
            rgb, _ = self._rgb(camera)
            return Frame(np.ascontiguousarray(rgb, dtype=np.float32), {}, style)
        names = () if style == "lines" else needed_aovs(sp if shaded else style, lt, self.has_roughness)
        names = tuple(dict.fromkeys(names + lines.aovs()))
        aovs = self.aovs(camera, names)
        if style in RAW_STYLES:
            img = aov_picture(aovs, style, bg)
        else:
            img = shade_aovs(aovs, sp, lt, camera, bg) if style != "lines" else None
            img = draw_lines(img, style, camera, aovs, self.field, lines, background=bg)
        return Frame(np.ascontiguousarray(img, dtype=np.float32), aovs, style)

    def render(self, camera, style: str, params=None, lines=None, light=None, res=None) -> np.ndarray:
        """One frame: linear RGB (H, W, 3) float32, the picture ``npr-mi render`` encodes to PNG.

        Parameters
        ----------
        camera : npr_mi.data.cameras.Camera
            The view.
        style : str
            One of :data:`npr_mi.stylize.STYLES`.
        params : parameter dataclass or dict, optional
            The shading style's parameters, or a dict of overrides of its defaults
            (:func:`npr_mi.stylize.style_params`); shaded styles only.
        lines : npr_mi.edges.LinesConfig, optional
            Silhouette / crease lines over the shaded styles (alone for ``style='lines'``).
        light : Light or str, optional
            ``point:x,y,z``, ``dir:x,y,z``, ``headlight`` (default) or ``fitted``.
        res : int, optional
            Render at this width instead of the camera's (same field of view).

        Returns
        -------
        (H, W, 3) float32
            Linear RGB over the background (raw data styles: display values,
            :func:`srgb_encoded` says which frames are colour).
        """
        return self.frame(camera, style, params, lines, light, res).image
