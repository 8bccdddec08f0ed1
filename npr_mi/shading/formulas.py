"""The NPR shading formulas, written once on Dr.Jit arrays.

Every renderer of npr-mi — the BSDF plugins, the ``npr`` integrator and the
field path (:func:`npr_mi.shading.field.shade_aovs`) — evaluates a style by
calling the functions of this module, so a style means the same thing on a
mesh and on a fitted field.

All functions share one signature::

    f(n, l, v, albedo, params, roughness=None) -> mi.Color3f

with

* ``n`` — the unit shading normal N,
* ``l`` — the unit direction from the surface point towards the light, L,
* ``v`` — the unit direction from the surface point towards the viewer, V,
* ``albedo`` — the diffuse colour k_d (``mi.Color3f``, linear RGB),
* ``params`` — the style's parameter dataclass (Python floats), or its
  :func:`as_jit` twin whose fields are opaque Dr.Jit scalars (a new parameter
  value then reuses the compiled kernel),
* ``roughness`` — optional roughness r in [0, 1] (``mi.Float``); when given,
  specular terms are scaled by (1 − r).

The three vectors may live in any common frame (world space, or the local
shading frame where N = (0, 0, 1)).  Colours are linear; sRGB encoding happens
only when an image is written (:func:`npr_mi.images.encode_srgb`).

Numerical safety: the half vector H = (L + V)/|L + V| is guarded (it is the
zero vector, so N·H = 0, when L = −V), powers clamp their base to [1e-30, 1]
so that α = 1000 underflows to 0 instead of producing NaN or inf, and every
dot product is clamped to [−1, 1].
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from types import SimpleNamespace

import drjit as dr
import mitsuba as mi

from npr_mi.jit import safe_normalize as _safe_normalize

# --------------------------------------------------------------- helpers ---

#: Lower clamp of the base of :func:`safe_pow` (a normal float32; log2 is finite).
POW_EPS = 1e-30


def safe_normalize(v, fallback=None):
    """``v / |v|``, or ``fallback`` (default: the zero vector) where ``v`` has no direction.

    The vector part of :func:`npr_mi.jit.safe_normalize`: no NaN/inf in values or gradients.
    """
    return _safe_normalize(v, fallback)[0]


def safe_dot(a, b):
    """``a · b`` clamped to [−1, 1] (for unit vectors, against rounding)."""
    return dr.clip(dr.dot(a, b), -1.0, 1.0)


def safe_pow(x, a):
    """``max(x, 0)^a`` for a >= 0 without NaN/inf: the base is clamped to [1e-30, 1].

    With a = 0 the result is 1 (the C convention 0⁰ = 1); large exponents
    (shininess 1000) underflow smoothly to 0.
    """
    return dr.power(dr.clip(x, POW_EPS, 1.0), a)


def half_vector(l, v):
    """H = (L + V)/|L + V|; the zero vector where L = −V (so that N·H = 0)."""
    return safe_normalize(l + v)


def as_jit(params):
    """A twin of a parameter dataclass whose numbers are opaque Dr.Jit scalars.

    Formulas evaluated with the twin compile to a kernel that takes the
    parameter values as inputs, so changing a value (a new shininess, another
    Gooch preset) reuses the kernel instead of compiling a new one.  Tuples
    (toon thresholds and levels) become tuples of opaque scalars; their length
    (the number of bands) stays part of the kernel.
    """
    out = {}
    for f in fields(params):
        val = getattr(params, f.name)
        if isinstance(val, tuple):
            out[f.name] = tuple(dr.opaque(mi.Float, float(x)) for x in val)
        elif isinstance(val, bool) or val is None:
            out[f.name] = val
        else:
            out[f.name] = dr.opaque(mi.Float, float(val))
    return SimpleNamespace(**out)


def _check(name: str, value, lo: float | None = 0.0, hi: float | None = None) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {v}")
    if lo is not None and v < lo:
        raise ValueError(f"{name}: must be >= {lo}, got {v}")
    if hi is not None and v > hi:
        raise ValueError(f"{name}: must be <= {hi}, got {v}")
    return v


class _Params:
    """Common behaviour of the parameter dataclasses."""

    style: str = ""

    @property
    def formula(self):
        """The shading function of this style (``f(n, l, v, albedo, params, roughness)``)."""
        return STYLES[self.style][0]

    def to_dict(self) -> dict:
        """JSON-serialisable description, including the style name."""
        d = asdict(self)
        d = {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
        return {"style": self.style, **d}


#: The base class of every style's parameter dataclass (its ``style`` is the style's name).
StyleParams = _Params


# ------------------------------------------------------------- specular ---

def specular_term(n, l, v, k_s, shininess, roughness=None):
    """k_s · max(N·H, 0)^α, times (1 − r) when a roughness r is given (``mi.Float``)."""
    h = half_vector(l, v)
    s = k_s * safe_pow(safe_dot(n, h), shininess)
    if roughness is not None:
        s = s * (1.0 - dr.clip(roughness, 0.0, 1.0))
    return s


# ----------------------------------------------------------- Blinn-Phong ---

@dataclass(frozen=True)
class BlinnPhongParams(_Params):
    """Parameters of :func:`blinn_phong` (and :func:`specular_only`).

    Parameters
    ----------
    ambient : float
        k_a, the ambient coefficient (the ambient colour is k_a·k_d).
    specular : float
        k_s, the specular coefficient (a white highlight).
    shininess : float
        α, the Blinn-Phong exponent (>= 0).
    """

    ambient: float = 0.1
    specular: float = 0.5
    shininess: float = 32.0
    style = "blinn_phong"

    def __post_init__(self):
        object.__setattr__(self, "ambient", _check("ambient", self.ambient))
        object.__setattr__(self, "specular", _check("specular", self.specular))
        object.__setattr__(self, "shininess", _check("shininess", self.shininess))


def blinn_phong(n, l, v, albedo, params, roughness=None):
    """Blinn-Phong: i = k_a·k_d + k_d·max(L·N, 0) + k_s·max(N·H, 0)^α.

    When ``roughness`` is given the specular term is scaled by (1 − roughness).
    The terms are taken as written, with no visibility gate on the specular
    term (it fades as N·H drops when the light goes behind the surface).
    """
    albedo = mi.Color3f(albedo)
    diffuse = dr.fmax(safe_dot(l, n), 0.0)
    spec = specular_term(n, l, v, params.specular, params.shininess, roughness)
    return albedo * (params.ambient + diffuse) + spec


@dataclass(frozen=True)
class SpecularParams(_Params):
    """Parameters of :func:`specular_only`: k_s (``specular``) and α (``shininess``)."""

    specular: float = 1.0
    shininess: float = 32.0
    style = "specular"

    def __post_init__(self):
        object.__setattr__(self, "specular", _check("specular", self.specular))
        object.__setattr__(self, "shininess", _check("shininess", self.shininess))


def specular_only(n, l, v, albedo, params, roughness=None):
    """The Blinn-Phong specular term alone, k_s·max(N·H, 0)^α (·(1 − r)); ``albedo`` is unused."""
    return mi.Color3f(specular_term(n, l, v, params.specular, params.shininess, roughness))


# ------------------------------------------------------------------ Gooch ---

@dataclass(frozen=True)
class GoochParams(_Params):
    """Parameters of :func:`gooch` (cool-to-warm shading, Gooch et al. 1998).

    Parameters
    ----------
    b : float
        Blue of the cool colour k_cool = (0, 0, b) + α·k_d.
    y : float
        Yellow of the warm colour k_warm = (y, y, 0) + β·k_d.
    alpha : float
        α, the share of the albedo in the cool colour.
    beta : float
        β, the share of the albedo in the warm colour.
    specular : float
        k_s of an optional Blinn-Phong highlight added on top (0: none).
    shininess : float
        α of that highlight.
    """

    b: float = 0.4
    y: float = 0.4
    alpha: float = 0.2
    beta: float = 0.6
    specular: float = 0.0
    shininess: float = 32.0
    style = "gooch"

    def __post_init__(self):
        for name in ("b", "y", "alpha", "beta", "specular", "shininess"):
            object.__setattr__(self, name, _check(name, getattr(self, name)))

    @classmethod
    def preset(cls, name: str, **overrides) -> "GoochParams":
        """A named preset (see :data:`GOOCH_PRESETS`), with optional overrides."""
        if name not in GOOCH_PRESETS:
            raise ValueError(f"preset: unknown Gooch preset {name!r} "
                             f"(expected one of {', '.join(GOOCH_PRESETS)})")
        return cls(**{**asdict(GOOCH_PRESETS[name]), **overrides})


#: Gooch et al. 1998: b = 0.4, y = 0.4, α = 0.2, β = 0.6.
GOOCH_1998 = GoochParams(b=0.4, y=0.4, alpha=0.2, beta=0.6)
#: A paper-style variant: b = 0.5, y = 0.25, α = 0.25, β = 0.55.
GOOCH_PAPER = GoochParams(b=0.5, y=0.25, alpha=0.25, beta=0.55)
GOOCH_PRESETS = {"gooch1998": GOOCH_1998, "paper": GOOCH_PAPER}


def gooch(n, l, v, albedo, params, roughness=None):
    """Gooch cool-to-warm: t·k_warm + (1 − t)·k_cool with t = (1 + L·N)/2.

    k_cool = (0, 0, b) + α·k_d, k_warm = (y, y, 0) + β·k_d.  The side facing
    the light (L·N = 1, t = 1) is warm, the side facing away cool.  With
    ``specular > 0`` a Blinn-Phong highlight k_s·max(N·H, 0)^α (·(1 − r)) is added.
    """
    albedo = mi.Color3f(albedo)
    k_cool = mi.Color3f(0.0, 0.0, params.b) + params.alpha * albedo
    k_warm = mi.Color3f(params.y, params.y, 0.0) + params.beta * albedo
    t = 0.5 * (1.0 + safe_dot(l, n))
    c = t * k_warm + (1.0 - t) * k_cool
    if not _is_zero(params.specular):
        c = c + specular_term(n, l, v, params.specular, params.shininess, roughness)
    return c


def _is_zero(x) -> bool:
    """True only for a Python number equal to 0 (opaque Dr.Jit values keep their term)."""
    return isinstance(x, (int, float)) and x == 0


# ------------------------------------------------------------------- toon ---

@dataclass(frozen=True)
class ToonParams(_Params):
    """Parameters of :func:`toon` (hard bands on L·N).

    Parameters
    ----------
    thresholds : tuple of float
        t_1 < … < t_{N−1}, strictly increasing: band k covers t_k <= L·N < t_{k+1}
        (a value exactly at a threshold belongs to the band above it).
    levels : tuple of float
        The N band intensities, darkest band first; the colour of band k is
        levels[k]·k_d.  The default (0.1, 1.0) is "shadow = ambient·albedo,
        lit = albedo" split at L·N = 0.4.
    rim : float
        Strength of a white rim light rim·(1 − N·V)^p (0: none).
    rim_power : float
        p, the rim exponent.
    specular : float
        Strength of a white hard-edged specular spot (0: none).
    shininess : float
        α of the spot's Blinn-Phong lobe.
    spot_threshold : float
        The spot is on where (1 − r)·max(N·H, 0)^α >= spot_threshold.
    """

    thresholds: tuple = (0.4,)
    levels: tuple = (0.1, 1.0)
    rim: float = 0.0
    rim_power: float = 4.0
    specular: float = 0.0
    shininess: float = 64.0
    spot_threshold: float = 0.5
    style = "toon"

    def __post_init__(self):
        th = tuple(_check(f"thresholds[{i}]", t, lo=None) for i, t in enumerate(_as_tuple(self.thresholds, "thresholds")))
        lv = tuple(_check(f"levels[{i}]", t) for i, t in enumerate(_as_tuple(self.levels, "levels")))
        if len(lv) < 1:
            raise ValueError("levels: at least one band level is required")
        if len(lv) != len(th) + 1:
            raise ValueError(f"levels: {len(th)} thresholds make {len(th) + 1} bands, "
                             f"but {len(lv)} levels were given")
        for i in range(1, len(th)):
            if not th[i] > th[i - 1]:
                raise ValueError(f"thresholds: must be strictly increasing, got {list(th)}")
        object.__setattr__(self, "thresholds", th)
        object.__setattr__(self, "levels", lv)
        for name in ("rim", "rim_power", "specular", "shininess"):
            object.__setattr__(self, name, _check(name, getattr(self, name)))
        object.__setattr__(self, "spot_threshold",
                           _check("spot_threshold", self.spot_threshold, lo=0.0, hi=1.0))

    @property
    def bands(self) -> int:
        return len(self.levels)


def _as_tuple(x, name):
    if isinstance(x, str):
        x = [s for s in x.replace(",", " ").split() if s]
    try:
        return tuple(x)
    except TypeError:
        return (x,)


def toon_level(ndl, thresholds, levels):
    """The band intensity of ``ndl`` = L·N: levels[k] where t_k <= L·N < t_{k+1}."""
    lvl = mi.Float(levels[0]) if not isinstance(levels[0], mi.Float) else levels[0]
    for t, level in zip(thresholds, levels[1:]):
        lvl = dr.select(ndl >= t, level, lvl)
    return lvl


def toon(n, l, v, albedo, params, roughness=None):
    """Toon: levels[k]·k_d in band k of L·N, plus an optional rim and hard specular spot.

    rim: + rim·(1 − N·V)^p (white); spot: + specular (white) where
    (1 − r)·max(N·H, 0)^α >= spot_threshold.
    """
    albedo = mi.Color3f(albedo)
    ndl = safe_dot(l, n)
    c = albedo * toon_level(ndl, params.thresholds, params.levels)
    if not _is_zero(params.rim):
        c = c + params.rim * safe_pow(1.0 - safe_dot(n, v), params.rim_power)
    if not _is_zero(params.specular):
        lobe = specular_term(n, l, v, 1.0, params.shininess, roughness)
        c = c + dr.select(lobe >= params.spot_threshold, params.specular, 0.0)
    return c


# ---------------------------------------------------------------- registry ---

#: style name -> (formula, parameter dataclass)
STYLES = {
    "blinn_phong": (blinn_phong, BlinnPhongParams),
    "specular": (specular_only, SpecularParams),
    "gooch": (gooch, GoochParams),
    "toon": (toon, ToonParams),
}
_ALIASES = {"specular_only": "specular", "blinnphong": "blinn_phong", "phong": "blinn_phong"}


def style_of(style) -> _Params:
    """The parameter object of a style: ``style`` itself when it is one, else the named style's defaults.

    The one place a style name becomes a typed object; code below the
    command-line and plugin boundaries passes that object on (its ``style``
    is the canonical name, its :attr:`~_Params.formula` the function to call).

    Raises
    ------
    ValueError
        For an unknown name (naming the styles there are) or another type.
    """
    if isinstance(style, _Params) and type(style) in {cls for _, cls in STYLES.values()}:
        return style
    return resolve_style(style)[2]


def resolve_style(style):
    """``(name, formula, params)`` of a style given by name or by a parameter dataclass.

    Parameters
    ----------
    style : str or parameter dataclass
        ``"blinn_phong"``, ``"specular"`` (alias ``"specular_only"``),
        ``"gooch"``, ``"toon"`` (defaults), or an instance of
        :class:`BlinnPhongParams`, :class:`SpecularParams`,
        :class:`GoochParams` or :class:`ToonParams`.
    """
    if isinstance(style, str):
        name = _ALIASES.get(style, style)
        if name not in STYLES:
            raise ValueError(f"style: unknown shading style {style!r} "
                             f"(expected one of {', '.join(STYLES)})")
        fn, cls = STYLES[name]
        return name, fn, cls()
    for name, (fn, cls) in STYLES.items():
        if type(style) is cls:
            return name, fn, style
    raise ValueError(f"style: expected a style name or a parameter object, got {type(style).__name__}")
