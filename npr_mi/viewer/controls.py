"""What the viewer's controls edit: specs generated from the typed parameter classes, and the settings.

:func:`param_specs` reads a parameter dataclass (a style's
:class:`~npr_mi.shading.formulas.StyleParams`, :class:`~npr_mi.edges.scan.ScanConfig`,
:class:`~npr_mi.edges.creases.CreaseConfig`) and returns one :class:`ParamSpec` per
field: its kind (number, integer, list of numbers, choice, switch), its default, and
the range its own validation accepts, found by asking the class (a value far below
and far above the default is tried and the bound read from the message), so a new
field or a new bound shows up in the GUI without editing the viewer.  The docstring's
``name : {a, b}`` lines give the choices of string and integer fields and the hints.

:class:`ViewSettings` is the state of the controls as the typed objects
:class:`npr_mi.frame.FrameRenderer` takes, and :meth:`ViewSettings.command` the
``npr-mi render`` command line that draws the same picture.
"""
from __future__ import annotations

import math
import re
import shlex
from dataclasses import MISSING, dataclass, fields

#: A number in a validation message (``must be >= 0``, ``must lie in [0, 1]``).
_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_FAR = 1e9


@dataclass(frozen=True)
class ParamSpec:
    """One control of a parameter dataclass.

    Attributes
    ----------
    name : str
        The field name.
    kind : {"float", "int", "floats", "choice", "bool"}
        Slider (float, int), comma-separated numbers (tuples), dropdown, checkbox.
    default : object
        The field's default (for ``floats`` the text ``"0.1, 1"``).
    lo, hi : float
        Slider range: the bounds the class accepts where it has them, else a span
        around the default.
    step : float
        Slider step.
    choices : tuple
        Options of a ``choice`` field.
    hint : str
        The docstring's description of the field (first sentence).
    """

    name: str
    kind: str
    default: object
    lo: float = 0.0
    hi: float = 1.0
    step: float = 0.01
    choices: tuple = ()
    hint: str = ""


def _docs(cls) -> dict:
    """``{name: (type text, description)}`` from the numpydoc Parameters/Attributes section."""
    out, cur = {}, None
    for line in (cls.__doc__ or "").splitlines():
        m = re.match(r"^\s{4}(\w+)\s*:\s*(.+)$", line)
        if m and not line.startswith(" " * 8):
            cur = m.group(1)
            out[cur] = [m.group(2).strip(), ""]
        elif cur and line.startswith(" " * 8):
            out[cur][1] += " " + line.strip()
        elif not line.strip():
            cur = None
    return {k: (t, d.strip()) for k, (t, d) in out.items()}


def _accepts(cls, base: dict, name: str, value):
    """None when ``cls(**base, name=value)`` validates, else its error message."""
    try:
        obj = cls(**{**base, name: value})
        if hasattr(obj, "validate"):
            obj.validate()
    except (ValueError, TypeError) as e:
        return str(e)
    return None


def _bound(msg: str | None, side: str):
    """The bound a validation message states on ``side`` ('lo' or 'hi'), or None."""
    if msg is None:
        return None
    m = re.search(rf"[\[(]\s*({_NUM})\s*,\s*({_NUM})\s*[\])]", msg) or re.search(rf"({_NUM})\s*\.\.\s*({_NUM})", msg)
    if m:
        return float(m.group(1) if side == "lo" else m.group(2))
    m = re.search(rf"{'>' if side == 'lo' else '<'}=?\s*({_NUM})", msg)
    return float(m.group(1)) if m else None


def _nice(x: float) -> float:
    """The smallest of 1, 2, 5 × 10^k that is >= x."""
    if x <= 0:
        return 1.0
    e = 10.0 ** math.floor(math.log10(x))
    return next(m * e for m in (1, 2, 5, 10) if m * e >= x - 1e-12)


def param_specs(cls, base=None) -> list[ParamSpec]:
    """The controls of parameter dataclass ``cls`` (defaults from ``base``, an instance, if given).

    Fields whose default is None (computed from the field when unset) and
    private ones are left out; booleans become switches, strings and integers
    with a ``{a, b}`` type in the docstring dropdowns, tuples of numbers text
    fields, other numbers sliders over the range the class accepts.
    """
    docs = _docs(cls)
    inst = base if base is not None else cls()
    values = {f.name: getattr(inst, f.name) for f in fields(cls)}
    out = []
    for f in fields(cls):
        name, d = f.name, values[f.name]
        if name.startswith("_") or d is None or f.default is MISSING and f.default_factory is MISSING:
            continue
        ty, desc = docs.get(name, ("", ""))
        hint = re.split(r"\.\s+(?=[A-Z])", desc)[0].strip()
        choice = re.match(r"^\{(.+)\}", ty)
        if isinstance(d, bool):
            out.append(ParamSpec(name, "bool", d, hint=hint))
        elif choice and isinstance(d, (str, int)):
            opts = tuple(type(d)(s.strip().strip("\"'")) for s in choice.group(1).split(","))
            out.append(ParamSpec(name, "choice", d, choices=opts, hint=hint))
        elif isinstance(d, str):
            continue  # free text settings (a mode set elsewhere) are not controls
        elif isinstance(d, tuple):
            out.append(ParamSpec(name, "floats", ", ".join(f"{x:g}" for x in d), hint=hint))
        elif isinstance(d, (int, float)):
            is_int = isinstance(d, int)
            lo = _bound(_accepts(cls, values, name, -_FAR), "lo")
            hi = _bound(_accepts(cls, values, name, _FAR), "hi")
            span = _nice(max(1.0, 4.0 * abs(float(d))))
            lo = float(lo) if lo is not None else -span
            hi = float(hi) if hi is not None else max(span, lo + 1.0)
            step = 1.0 if is_int else _nice((hi - lo) / 1000.0)
            out.append(ParamSpec(name, "int" if is_int else "float", d, lo, hi, step, hint=hint))
    return out


def parse_floats(text: str, name: str) -> tuple:
    """Comma- or space-separated finite numbers of a text control."""
    try:
        vals = tuple(float(s) for s in str(text).replace(",", " ").split())
    except ValueError:
        raise ValueError(f"{name}: expected comma-separated numbers, got {text!r}") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name}: expected finite numbers, got {text!r}")
    return vals


# ------------------------------------------------------------- settings ---

@dataclass
class ViewSettings:
    """What the controls say: style, its parameters, lines, light and background.

    Attributes
    ----------
    style : str
        One of :data:`npr_mi.stylize.STYLES`.
    params : StyleParams or None
        The shading style's parameters (None for the other styles).
    lines : npr_mi.edges.LinesConfig
        Silhouettes and creases.
    light : str
        ``headlight``, ``dir:x,y,z``, ``point:x,y,z`` or ``fitted``.
    background : (3,) float
        Linear RGB.
    """

    style: str = "gooch"
    params: object = None
    lines: object = None
    light: str = "headlight"
    background: tuple = (1.0, 1.0, 1.0)

    def render_args(self) -> dict:
        """Keyword arguments of :meth:`npr_mi.frame.FrameRenderer.render` (camera aside)."""
        return {"style": self.style, "params": self.params, "lines": self.lines, "light": self.light}

    def command(self, fit, views: str = "orbit:8", dataset=None, res: int | None = None,
                out: str = "out/view") -> str:
        """The ``npr-mi render`` command line drawing these settings for ``views``.

        Parameters that ``render`` has no flag for (scan thresholds, crease
        parameters other than the angle) follow as a ``#`` comment.
        """
        from ..edges.creases import CreaseConfig
        from ..edges.scan import ScanConfig

        args = ["npr-mi", "render", str(fit), "--style", self.style]
        if self.light != "headlight":
            args += ["--light", self.light]
        args += ["--views", views]
        if dataset is not None:
            args += ["--dataset", str(dataset)]
        if res is not None:
            args += ["--res", str(int(res))]
        if tuple(self.background) != (1.0, 1.0, 1.0):
            args += ["--background", ",".join(f"{v:.9g}" for v in self.background)]
        if self.params is not None:
            default = type(self.params)()
            for f in fields(self.params):
                v = getattr(self.params, f.name)
                if v != getattr(default, f.name):
                    txt = ",".join(f"{x:.9g}" for x in v) if isinstance(v, tuple) else f"{v:.9g}"
                    args += ["--param", f"{f.name}={txt}"]
        skipped = []
        ln = self.lines
        if ln is not None and ln.active:
            if ln.edges != ("scan-opacity" if self.style == "lines" else "none"):
                args += ["--edges", ln.edges]
            if ln.creases != "none":
                args += ["--creases", ln.creases]
            if tuple(ln.line_weight) != (1.0, 1.0):
                args += ["--line-weight", ",".join(f"{v:.9g}" for v in ln.line_weight)]
            if ln.line_style != "euclidean":
                args += ["--line-style", ln.line_style]
            crease = dict(ln.crease)
            if ln.creases == "volume" and crease.get("crease_angle", 30.0) != CreaseConfig().crease_angle:
                args += ["--crease-angle", f"{crease.pop('crease_angle'):.9g}"]
            crease.pop("crease_angle", None)
            d_scan, d_cr = ScanConfig().to_dict(), CreaseConfig().to_dict()
            if ln.edges.startswith("scan"):
                skipped += [f"{k}={v}" for k, v in ln.scan.items() if k != "mode" and d_scan.get(k) != v]
            if ln.creases == "volume":
                skipped += [f"{k}={v}" for k, v in crease.items() if d_cr.get(k) != v]
        elif self.style == "lines":
            args += ["--edges", "none"]
        args += ["--out", out]
        line = " ".join(shlex.quote(a) for a in args)
        if skipped:
            line += "  # render has no flag for: " + " ".join(skipped)
        return line
