"""Style entries of a job file: each entry × each point of its sweep becomes one :class:`RenderSpec`."""
from __future__ import annotations

import itertools
import re
from dataclasses import dataclass

from .checks import _Check, _shown

#: Upper bounds of the render settings, checked before anything runs.
MAX_RENDER_RES = 4096
MAX_RENDER_SPP = 64
MAX_ORBIT_VIEWS = 3600
_RENDER = ("views", "res", "light", "background", "spp", "line_weight", "line_style")
_STYLE = ("name", "style", "params", "edges", "creases", "scan", "crease", "sweep") + _RENDER
_SWEEP_GROUPS = ("params", "scan", "crease")
_SAFE = re.compile(r"^[A-Za-z0-9_.,+-]{1,40}$")


@dataclass
class RenderSpec:
    """One render set of every source: a style with its parameters and lines at one sweep point."""

    column: str        # unique label, also the folder name under <source>/render/
    label: str         # the style entry's name
    group: int         # index of the style entry (one row of the contact sheet per swept entry)
    point: dict        # the sweep values of this render set ({} when not swept)
    style: str
    params: dict       # style parameter overrides (for npr_mi.stylize.style_params)
    lines: dict        # npr_mi.edges.LinesConfig fields
    views: str = "test"
    res: int | None = None
    light: str = "dataset"
    background: tuple = (1.0, 1.0, 1.0)
    spp: int = 1

    def to_dict(self) -> dict:
        return {"style": self.style, "params": self.params, "lines": self.lines, "views": self.views,
                "res": self.res, "light": self.light, "background": list(self.background), "spp": self.spp}


def _render_settings(c: _Check, where: str, t: dict, base: dict) -> dict:
    from ..shading.lights import parse_light
    from ..stylize import parse_background, parse_views

    r = dict(base)
    if "views" in t:
        views = c.string(f"{where}.views", t["views"])
        kind, n = c.wrap(f"{where}.views", parse_views, views)
        if n is not None and n > MAX_ORBIT_VIEWS:
            c.fail(f"{where}.views", f"at most orbit:{MAX_ORBIT_VIEWS}, got {views!r}")
        r["views"] = views
    if "res" in t:
        r["res"] = c.integer(f"{where}.res", t["res"], 8, MAX_RENDER_RES)
    if "spp" in t:
        r["spp"] = c.integer(f"{where}.spp", t["spp"], 1, MAX_RENDER_SPP)
    if "light" in t:
        light = c.string(f"{where}.light", t["light"])
        if light.lower() not in ("dataset", "fitted"):
            c.wrap(f"{where}.light", parse_light, light)
        r["light"] = light.lower() if light.lower() in ("dataset", "fitted") else light
    if "background" in t:
        r["background"] = c.wrap(f"{where}.background", parse_background, t["background"])
    if "line_weight" in t:
        r["line_weight"] = t["line_weight"]
    if "line_style" in t:
        r["line_style"] = c.string(f"{where}.line_style", t["line_style"])
    return r


def _check_spec(c: _Check, where: str, spec: RenderSpec) -> None:
    """Build the style parameters and lines of ``spec`` once, as the render will."""
    from ..edges import LinesConfig
    from ..shading.formulas import STYLES as SHADED
    from ..stylize import STYLES, style_params

    if spec.style not in STYLES:
        c.fail(f"{where}.style", f"expected one of {', '.join(STYLES)}, got {spec.style!r}")
    if spec.params and spec.style not in SHADED:
        c.fail(f"{where}.params", f"style {spec.style!r} takes no parameters")
    for k, v in spec.params.items():
        ok = isinstance(v, (int, float, str)) or (isinstance(v, list) and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v))
        if isinstance(v, bool) or not ok:
            c.fail(f"{where}.params.{k}", f"expected a number, a list of numbers or a string, got {_shown(v)}")
    if spec.style in SHADED:
        c.wrap(f"{where}.params", style_params, spec.style, spec.params)
    from dataclasses import fields

    from ..edges.creases import CreaseConfig
    from ..edges.scan import ScanConfig

    for group, cls in (("scan", ScanConfig), ("crease", CreaseConfig)):
        known = [f.name for f in fields(cls) if f.name != "mode"]
        for k in spec.lines[group]:
            if k not in known:
                c.fail(f"{where}.{group}.{k}", f"unknown parameter (known: {', '.join(known)})")
    lines = c.wrap(where, lambda: LinesConfig(**spec.lines).validate())
    if lines.active and spec.style not in tuple(SHADED) + ("lines",):
        c.fail(f"{where}.edges", f"lines are drawn on the shaded styles and 'lines', not {spec.style!r}")
    spec.lines = lines.to_dict()
    if spec.light == "fitted" and spec.style == "rgb":
        c.fail(f"{where}.light", "style 'rgb' always uses the fitted lights; leave light out")


def _styles(c: _Check, doc: dict, defaults: dict) -> list:
    items = doc.get("styles")
    if not isinstance(items, list) or not items:
        c.fail("styles", "expected at least one [[styles]] table")
    specs, labels = [], set()
    for i, t in enumerate(items):
        where = f"styles[{i}]"
        c.table(where, t, _STYLE)
        if "style" not in t:
            c.fail(where, "needs a style (e.g. style = \"gooch\")")
        style = c.string(f"{where}.style", t["style"])
        label = c.name(f"{where}.name", t.get("name", style))
        if label in labels:
            c.fail(f"{where}.name", f"{label!r} names two style entries (give one a name = ...)")
        labels.add(label)
        r = _render_settings(c, where, t, defaults)
        params = c.mapping(f"{where}.params", t.get("params", {}))
        lines = {"edges": t.get("edges", "scan-opacity" if style == "lines" else "none"),
                 "creases": t.get("creases", "none"),
                 "scan": c.mapping(f"{where}.scan", t.get("scan", {})),
                 "crease": c.mapping(f"{where}.crease", t.get("crease", {}))}
        for k in ("line_weight", "line_style"):
            if k in r:
                lines[k] = r[k]
        sweep = c.mapping(f"{where}.sweep", t.get("sweep", {}))
        axes = []
        for key, values in sweep.items():
            group, _, sub = key.partition(".")
            if key != "line_weight" and (group not in _SWEEP_GROUPS or not sub):
                c.fail(f"{where}.sweep.{key}", "expected params.NAME, scan.NAME, crease.NAME or line_weight")
            if not isinstance(values, list) or not values:
                c.fail(f"{where}.sweep.{key}", f"expected a non-empty list of values, got {_shown(values)}")
            axes.append((key, values))
        for values in itertools.product(*[v for _, v in axes]):
            point = {k: v for (k, _), v in zip(axes, values)}
            p, ln = dict(params), {k: (dict(v) if isinstance(v, dict) else v) for k, v in lines.items()}
            for key, v in point.items():
                group, _, sub = key.partition(".")
                if key == "line_weight":
                    ln["line_weight"] = v
                elif group == "params":
                    p[sub] = v
                else:
                    ln[group][sub] = v
            for k, v in point.items():
                if not _SAFE.match(_fmt(v)):
                    c.fail(f"{where}.sweep.{k}", f"values must be numbers, lists of numbers or simple names "
                                                 f"(they name folders), got {_shown(v)}")
            column = label + "".join(f"@{k.split('.')[-1]}={_fmt(v)}" for k, v in point.items())
            spec = RenderSpec(column=column, label=label, group=i, point=point, style=style, params=p,
                              lines=ln, views=r.get("views", "test"), res=r.get("res"),
                              light=r.get("light", "dataset"), background=tuple(r.get("background", (1, 1, 1))),
                              spp=r.get("spp", 1))
            at = f"{where}.sweep({', '.join(f'{k}={_fmt(v)}' for k, v in point.items())})" if point else where
            _check_spec(c, at, spec)
            specs.append(spec)
    return specs


def _fmt(v) -> str:
    if isinstance(v, list):
        return ",".join(_fmt(x) for x in v)
    return f"{v:g}" if isinstance(v, float) else str(v)


