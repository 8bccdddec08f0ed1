"""The viewer's control panel, generated on a viser GUI from the parameter classes.

:class:`Controls` adds one folder per concern (view, the parameters of each shading
style, lines with the scan and crease parameters, camera, output); the style,
scan and crease folders come from :func:`npr_mi.viewer.controls.param_specs`.
:meth:`Controls.settings` reads the controls into a
:class:`~npr_mi.viewer.controls.ViewSettings`, raising ``ValueError`` (naming the
control) for a value the parameter classes refuse.
"""
from __future__ import annotations

from ..edges.creases import CreaseConfig
from ..edges.lines import CREASE_METHODS, EDGE_METHODS, LINE_STYLES, LinesConfig
from ..edges.scan import ScanConfig
from ..shading.formulas import GOOCH_PRESETS, STYLES as SHADED_STYLES
from ..stylize import parse_background, style_params
from .controls import ViewSettings, param_specs, parse_floats

#: Light kinds of the light dropdown (``fitted`` only for fields with fitted lights).
LIGHT_KINDS = ("headlight", "dir", "point")
#: Slider range of the light vector (a direction, or a point in world units).
LIGHT_RANGE = 4.0
#: Widest line width the slider offers, pixels (``npr-mi render`` accepts up to 32).
LINE_WEIGHT_MAX = 8.0


def add_spec(gui, spec, value=None):
    """One viser control for a :class:`~npr_mi.viewer.controls.ParamSpec`."""
    v = spec.default if value is None else value
    hint = spec.hint or None
    if spec.kind == "bool":
        return gui.add_checkbox(spec.name, bool(v), hint=hint)
    if spec.kind == "choice":
        opts = tuple(str(c) for c in spec.choices)
        return gui.add_dropdown(spec.name, opts, initial_value=str(v), hint=hint)
    if spec.kind == "floats":
        return gui.add_text(spec.name, str(v), hint=hint)
    if spec.kind == "int":
        return gui.add_slider(spec.name, min=int(spec.lo), max=int(spec.hi), step=1, initial_value=int(v), hint=hint)
    return gui.add_slider(spec.name, min=spec.lo, max=spec.hi, step=spec.step, initial_value=float(v), hint=hint)


def read_spec(spec, handle):
    """The value of a control as its parameter class takes it."""
    v = handle.value
    if spec.kind == "floats":
        return parse_floats(v, spec.name)
    if spec.kind == "choice":
        return type(spec.default)(v)
    if spec.kind == "int":
        return int(round(float(v)))
    if spec.kind == "float":
        return float(v)
    return bool(v)


class Controls:
    """The control panel of the viewer.

    Parameters
    ----------
    gui : viser.GuiApi
        Where to add the controls (the server's: shared by every browser).
    styles : sequence of str
        The styles the field can be drawn in.
    fitted : bool
        Offer the ``fitted`` light (the field holds fitted lights).
    views : list of str
        Names of the cameras to jump to.
    on_change : callable
        Called with no argument when a rendering control changes.
    """

    def __init__(self, gui, styles, fitted: bool, views: list, on_change):
        self.gui = gui
        self.on_change = on_change
        self.status = gui.add_markdown("connecting…")
        with gui.add_folder("View"):
            self.style = gui.add_dropdown("style", tuple(styles), initial_value="gooch",
                                          hint="every style of npr-mi render")
            kinds = LIGHT_KINDS + (("fitted",) if fitted else ())
            self.light_kind = gui.add_dropdown("light", kinds, initial_value="headlight",
                                               hint="dir: direction of travel; point: position in world units")
            self.light_xyz = [gui.add_slider(f"light {a}", min=-LIGHT_RANGE, max=LIGHT_RANGE, step=0.01,
                                             initial_value=v) for a, v in zip("xyz", (-0.5, -1.0, -0.6))]
            self.background = gui.add_text("background", "1, 1, 1", hint="linear RGB behind the object")
        self.style_specs, self.style_handles, self.style_folders = {}, {}, {}
        for name, (_, cls) in SHADED_STYLES.items():
            folder = gui.add_folder(f"{name} parameters")
            with folder:
                specs = param_specs(cls)
                self.style_specs[name] = specs
                if name == "gooch":
                    self.preset = gui.add_dropdown("preset", ("custom",) + tuple(GOOCH_PRESETS),
                                                   initial_value="custom", hint="sets b, y, alpha, beta")
                self.style_handles[name] = {s.name: add_spec(gui, s) for s in specs}
            self.style_folders[name] = folder
        with gui.add_folder("Lines"):
            self.edges = gui.add_dropdown("silhouettes", EDGE_METHODS, initial_value="none")
            self.creases = gui.add_dropdown("creases", CREASE_METHODS, initial_value="none")
            self.weight = [gui.add_slider(f"line weight {k}", min=0.0, max=LINE_WEIGHT_MAX, step=0.1,
                                          initial_value=1.0, hint=h)
                           for k, h in (("a", "width at the nearest depth"), ("b", "width at the farthest depth"))]
            self.line_style = gui.add_dropdown("line style", LINE_STYLES, initial_value="euclidean")
            with gui.add_folder("scan", expand_by_default=False):
                self.scan_specs = [s for s in param_specs(ScanConfig) if s.name != "mode"]
                self.scan_handles = {s.name: add_spec(gui, s) for s in self.scan_specs}
            with gui.add_folder("volume creases", expand_by_default=False):
                self.crease_specs = param_specs(CreaseConfig)
                self.crease_handles = {s.name: add_spec(gui, s) for s in self.crease_specs}
        with gui.add_folder("Camera"):
            self.view = gui.add_dropdown("view", tuple(views) or ("none",), initial_value=(views or ["none"])[0])
            self.goto = gui.add_button("Go to view", hint="put the camera of this browser on the chosen view")
        with gui.add_folder("Output"):
            self.save = gui.add_button("Save PNG", hint="the current view at full resolution, as npr-mi render writes it")
            self.record = gui.add_button("Record orbit video", hint="an orbit around the look-at point (MP4)")
            self.video_frames = gui.add_slider("video frames", min=2, max=240, step=1, initial_value=36,
                                               hint="frames of the orbit video (12 per second)")
            self.command = gui.add_text("render command", "", multiline=True,
                                        hint="the npr-mi render command line of these settings")
        for h in self._render_handles():
            h.on_update(lambda _e: self.on_change())
        self.style.on_update(lambda _e: self._show_style())
        self.preset.on_update(lambda _e: self._apply_preset())
        self._show_style()

    def _render_handles(self):
        yield from (self.style, self.light_kind, *self.light_xyz, self.background, self.edges, self.creases,
                    *self.weight, self.line_style)
        for hs in self.style_handles.values():
            yield from hs.values()
        yield from self.scan_handles.values()
        yield from self.crease_handles.values()

    def _show_style(self):
        for name, folder in self.style_folders.items():
            folder.visible = name == self.style.value

    def _apply_preset(self):
        if self.preset.value in GOOCH_PRESETS:
            p = GOOCH_PRESETS[self.preset.value]
            hs = self.style_handles["gooch"]
            for k in ("b", "y", "alpha", "beta"):
                hs[k].value = getattr(p, k)

    def light(self) -> str:
        """The light spec of the controls (``headlight``, ``dir:x,y,z``, ``point:x,y,z``, ``fitted``)."""
        kind = self.light_kind.value
        if kind in ("headlight", "fitted"):
            return kind
        x, y, z = (float(h.value) for h in self.light_xyz)
        return f"{kind}:{x:.9g},{y:.9g},{z:.9g}"

    def settings(self) -> ViewSettings:
        """The controls as typed settings; ``ValueError`` naming the control for a refused value."""
        from ..shading.lights import parse_light

        style = self.style.value
        light = self.light()
        if light != "fitted":
            try:
                parse_light(light)
            except ValueError as e:
                raise ValueError(f"light: {str(e).removeprefix('light: ')}") from None
        try:
            bg = parse_background(self.background.value)
        except ValueError as e:
            raise ValueError(str(e)) from None
        params = None
        if style in SHADED_STYLES:
            vals = {s.name: read_spec(s, self.style_handles[style][s.name]) for s in self.style_specs[style]}
            params = style_params(style, vals)
        scan = {s.name: read_spec(s, self.scan_handles[s.name]) for s in self.scan_specs}
        crease = {s.name: read_spec(s, self.crease_handles[s.name]) for s in self.crease_specs}
        lines = LinesConfig(edges=self.edges.value, creases=self.creases.value,
                            line_weight=tuple(float(h.value) for h in self.weight), line_style=self.line_style.value,
                            scan={k: v for k, v in scan.items() if ScanConfig().to_dict().get(k) != v},
                            crease={k: v for k, v in crease.items() if CreaseConfig().to_dict().get(k) != v})
        if style == "lines" and lines.edges == "none" and lines.creases == "none":
            lines.edges = "scan-opacity"  # the lines style draws something, as npr-mi render does
        if lines.active and style not in tuple(SHADED_STYLES) + ("lines",):
            lines = LinesConfig()  # lines are drawn on the shaded styles only
        lines.validate()
        return ViewSettings(style=style, params=params, lines=lines, light=light, background=bg)

    def say(self, text: str):
        """Show ``text`` (markdown) in the status line."""
        self.status.content = text

