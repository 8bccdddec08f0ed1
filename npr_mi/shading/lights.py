"""The one light of an NPR style: point, directional, or a headlight that follows the camera.

NPR styles are evaluated for a single light and without physical fall-off,
cosine or shadow terms: a light only supplies the unit direction L from a
surface point towards it.  Its intensity is not used (a pixel equals the
style's formula).

Spellings (the ``--light`` option, the ``light`` parameter of the ``npr``
integrator, :func:`parse_light`):

* ``point:x,y,z`` — a point light at (x, y, z): L = (p_light − p)/|p_light − p|;
* ``dir:x,y,z`` (or ``directional:x,y,z``) — a directional light whose light
  *travels* along (x, y, z), as Mitsuba's ``directional`` emitter: L = −d/|d|
  (``dir:0,-1,0`` lights the scene from above);
* ``headlight`` — a light at the eye: L = V.

Lights also come from a scene's Mitsuba emitters (:func:`light_from_emitter`,
:func:`light_from_scene`): ``point`` and ``spot`` become point lights at their
position, ``directional`` a directional light.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from .formulas import safe_normalize

KINDS = ("point", "directional", "headlight")
_SPELLING = "expected point:x,y,z, dir:x,y,z or headlight"


@dataclass(frozen=True)
class Light:
    """A single NPR light.

    Parameters
    ----------
    kind : {'point', 'directional', 'headlight'}
    vector : (3,) tuple of float, optional
        The position of a point light, or the direction in which a
        directional light travels (normalised here); ``None`` for a headlight.
    """

    kind: str = "headlight"
    vector: tuple | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"light: unknown kind {self.kind!r} ({_SPELLING})")
        if self.kind == "headlight":
            object.__setattr__(self, "vector", None)
            return
        if self.vector is None:
            raise ValueError(f"light: a {self.kind} light needs a vector x,y,z")
        v = np.asarray(self.vector, dtype=np.float64).reshape(-1)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ValueError(f"light: expected three finite numbers, got {self.vector!r}")
        if self.kind == "directional":
            n = float(np.linalg.norm(v))
            if n < 1e-12:
                raise ValueError("light: the direction of a directional light must not be zero")
            v = v / n
        object.__setattr__(self, "vector", tuple(float(x) for x in v))

    # --- spelling ----------------------------------------------------------
    def spec(self) -> str:
        """The ``--light`` spelling of this light (round-trips through :func:`parse_light`)."""
        if self.kind == "headlight":
            return "headlight"
        tag = "point" if self.kind == "point" else "dir"
        return f"{tag}:" + ",".join(f"{x:.9g}" for x in self.vector)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "vector": None if self.vector is None else list(self.vector)}

    # --- Dr.Jit --------------------------------------------------------------
    def jit_vector(self):
        """The light's vector as an opaque ``mi.Vector3f`` (new values reuse kernels)."""
        return mi.Vector3f(*(dr.opaque(mi.Float, x) for x in self.vector))

    def to_light(self, p, v, vector=None):
        """L, the unit direction from points ``p`` towards the light.

        Parameters
        ----------
        p : mi.Point3f
            Surface points (world space).
        v : mi.Vector3f
            Unit directions from the points towards the viewer (the headlight's
            L, and the fallback of a point light that sits on the surface).
        vector : mi.Vector3f, optional
            A precomputed :meth:`jit_vector` (to share one opaque value).
        """
        if self.kind == "headlight":
            return mi.Vector3f(v)
        vec = self.jit_vector() if vector is None else vector
        if self.kind == "point":
            return safe_normalize(mi.Vector3f(vec - p), mi.Vector3f(v))
        return dr.zeros(mi.Vector3f, dr.width(v)) - vec


HEADLIGHT = Light("headlight")


def parse_light(spec) -> Light:
    """A :class:`Light` from its spelling ``point:x,y,z``, ``dir:x,y,z`` or ``headlight``.

    A :class:`Light` is returned unchanged; ``None`` gives the headlight.
    Raises ``ValueError`` naming ``light`` for anything else.
    """
    if spec is None:
        return HEADLIGHT
    if isinstance(spec, Light):
        return spec
    if not isinstance(spec, str):
        raise ValueError(f"light: expected a string ({_SPELLING}), got {type(spec).__name__}")
    s = spec.strip()
    kind, _, rest = s.partition(":")
    kind = kind.strip().lower()
    if kind == "headlight":
        if rest.strip():
            raise ValueError(f"light: 'headlight' takes no coordinates, got {spec!r}")
        return HEADLIGHT
    kinds = {"point": "point", "dir": "directional", "directional": "directional"}
    if kind not in kinds:
        raise ValueError(f"light: unknown kind {kind!r} in {spec!r} ({_SPELLING})")
    parts = [x for x in rest.replace(" ", "").split(",") if x != ""] if rest else []
    if len(parts) != 3:
        raise ValueError(f"light: expected {kind}:x,y,z with three numbers, got {spec!r}")
    try:
        vec = tuple(float(x) for x in parts)
    except ValueError:
        raise ValueError(f"light: expected {kind}:x,y,z with three numbers, got {spec!r}") from None
    if not all(math.isfinite(x) for x in vec):
        raise ValueError(f"light: coordinates must be finite, got {spec!r}")
    return Light(kinds[kind], vec)


def _scalar3(value) -> tuple:
    a = np.array(value, dtype=np.float64).reshape(-1)
    return tuple(float(x) for x in a[:3])


def light_from_emitter(emitter) -> Light:
    """The NPR light of a Mitsuba emitter (``point``, ``spot`` or ``directional``).

    Raises ``ValueError`` naming the emitter's class for any other emitter.
    """
    name = emitter.class_name()
    params = mi.traverse(emitter)
    if name == "PointLight":
        return Light("point", _scalar3(params["position"]))
    if name in ("SpotLight", "DirectionalEmitter"):
        m = np.array(params["to_world"].matrix, dtype=np.float64).reshape(4, 4)
        if name == "SpotLight":
            return Light("point", tuple(m[:3, 3]))
        return Light("directional", tuple(m[:3, 2]))
    raise ValueError(f"light: emitter {name} is not a point, spot or directional light")


def light_from_scene(scene, default: Light | None = HEADLIGHT) -> Light | None:
    """The first point, spot or directional emitter of ``scene`` as a :class:`Light`.

    Other emitters (area lights, environment maps) are skipped; without a
    usable emitter ``default`` is returned.
    """
    for e in scene.emitters():
        try:
            return light_from_emitter(e)
        except ValueError:
            continue
    return default


def light_from_props(props) -> Light | None:
    """A light from plugin properties, or ``None`` when none is given.

    Accepts ``<string name="light" value="point:1,2,3"/>`` (the ``--light``
    spelling), or ``<point name="light_position" .../>`` /
    ``<vector name="light_direction" .../>``.
    """
    given = [k for k in ("light", "light_position", "light_direction") if k in props]
    if len(given) > 1:
        raise ValueError(f"light: give only one of {', '.join(given)}")
    if not given:
        return None
    key = given[0]
    if key == "light":
        return parse_light(props["light"])
    vec = _scalar3(props[key])
    return Light("point" if key == "light_position" else "directional", vec)


# --- the lights a fitted field's shading model renders -------------------------
#: Dataset light types (``lights.json``) the shading model of a fitted field renders.
MODEL_LIGHT_TYPES = ("directional", "point", "constant")


def model_lights(lights) -> list | None:
    """``lights`` (dataset light dicts) when the fitted model can shade with every one of them.

    Returns ``None`` for no lights or when any light has another type (an environment
    map, an area light, ...): the fit then estimates the lighting (SH environment and a
    sun), and renderers keep the lights the field was fitted with.
    """
    lights = list(lights or [])
    if not lights or any(not isinstance(L, dict) or L.get("type") not in MODEL_LIGHT_TYPES
                         for L in lights):
        return None
    return lights


# --- the light a fitted field estimated ------------------------------------------
#: The ``--light`` spelling that takes the light from the fitted field itself.
FITTED = "fitted"

_LUMA = np.array([0.2126, 0.7152, 0.0722])


#: Largest nearness ``u = R / d`` of a fitted sun (``R`` half the box's diagonal, ``d`` the
#: light's distance from the box's centre): the light stays outside the box's bounding sphere
#: by a quarter of its radius, so its irradiance over the box varies at most ``(1 ± u)²``-fold.
SUN_NEAR_MAX = 0.8


def sun_light_dict(direction, irradiance, near, bbox_min, bbox_max) -> dict:
    """A fitted sun as a dataset light dict (``lights.json`` conventions).

    Parameters
    ----------
    direction : (3,) floats
        Unit vector from the box's centre ``c`` toward the light, ``ω``.
    irradiance : (3,) floats
        RGB irradiance ``E`` the light gives at ``c`` (facing it).
    near : float
        Nearness ``u`` in ``[0, SUN_NEAR_MAX]``: 0 is a sun at infinity.
    bbox_min, bbox_max : (3,) floats
        The box ``R`` and ``c`` refer to.

    Returns
    -------
    dict
        ``{"type": "directional", "direction": −ω, "irradiance": E}`` for ``u = 0``, else
        ``{"type": "point", "position": c + ω R / u, "intensity": E (R / u)²}``.
    """
    w = np.asarray(direction, np.float64).reshape(3)
    w = w / max(float(np.linalg.norm(w)), 1e-12)
    E = np.asarray(irradiance, np.float64).reshape(3)
    u = float(near)
    if not 0.0 <= u <= SUN_NEAR_MAX:
        raise ValueError(f"near: expected a value in [0, {SUN_NEAR_MAX}], got {u}")
    if u == 0.0:
        return {"type": "directional", "direction": (-w).tolist(), "irradiance": E.tolist()}
    lo, hi = np.asarray(bbox_min, np.float64), np.asarray(bbox_max, np.float64)
    d = 0.5 * float(np.linalg.norm(hi - lo)) / u
    return {"type": "point", "position": (0.5 * (lo + hi) + w * d).tolist(), "intensity": (E * d * d).tolist()}


def fitted_sun_light(params, bbox_min, bbox_max) -> dict:
    """:func:`sun_light_dict` of fitted light parameters ``params`` (``sun_dir``, ``sun_E`` and
    optionally ``sun_near``; arrays), read as the shading model reads them: the irradiance's
    negative part dropped, the nearness clamped to ``[0, SUN_NEAR_MAX]`` (0 without it)."""
    vec = lambda k: np.asarray(params[k], np.float64).reshape(-1)  # noqa: E731
    u = float(np.clip(vec("sun_near")[0], 0.0, SUN_NEAR_MAX)) if "sun_near" in params else 0.0
    return sun_light_dict(vec("sun_dir")[:3], np.maximum(vec("sun_E")[:3], 0.0), u, bbox_min, bbox_max)


def fitted_lights_text(meta) -> str | None:
    """One line describing the lights a hidden-light fit estimated (its ``meta``): the sun as a
    direction and irradiance, or as the point light it came near as, and the ambient (the SH
    environment's constant radiance, grey mean); None for a field fitted with known lights."""
    meta = meta or {}
    if not has_fitted_lights(meta):
        return None
    f = lambda v: ", ".join(f"{x:.3g}" for x in v)  # noqa: E731
    parts = []
    sun = meta.get("sun_light")
    if isinstance(sun, dict) and sun.get("type") == "point":
        parts.append(f"point light at ({f(sun['position'])}), intensity {np.mean(sun['intensity']):.3g}")
    elif "sun_dir" in meta:
        d = np.asarray(meta["sun_dir"], np.float64)
        E = np.asarray(meta.get("sun_E", [0.0] * 3), np.float64)
        parts.append(f"sun toward ({f(d / max(np.linalg.norm(d), 1e-12))}), irradiance {E.mean():.3g}")
    if "env" in meta:
        from ..field.sh import constant_radiance

        parts.append(f"ambient {constant_radiance(meta['env']).mean():.3g}")
    return "fitted lights: " + "; ".join(parts)


def has_fitted_lights(meta) -> bool:
    """Whether a field's ``meta`` holds lights estimated by the fit (an environment or a sun)."""
    meta = meta or {}
    return any(k in meta for k in ("env", "sun_dir", "sun_E"))


def fitted_light(meta) -> Light:
    """The NPR light of a field fitted with unknown lights, from its ``meta``.

    The fitted sun as a point light where the fit brought it near (``sun_light``, see
    :func:`sun_light_dict`), else (``sun_dir``, the unit vector toward it) as a directional light; a
    fit without a sun gives the brightest direction of its SH environment (the
    luminance of the degree-1 band, ``[Y_1-1, Y_10, Y_11] ∝ [y, z, x]``).

    Raises
    ------
    ValueError
        Naming ``light`` when ``meta`` holds no fitted lights, or only a direction-less
        (constant) environment.
    """
    meta = meta or {}
    near = meta.get("sun_light")
    if isinstance(near, dict) and near.get("type") == "point":  # a fitted sun that came near
        pos = np.asarray(near.get("position", ()), np.float64).reshape(-1)
        if pos.shape == (3,) and np.all(np.isfinite(pos)):
            return Light("point", tuple(pos))
    if "sun_dir" in meta:
        d = np.asarray(meta["sun_dir"], np.float64).reshape(-1)
        if d.shape == (3,) and np.all(np.isfinite(d)) and np.linalg.norm(d) > 1e-12:
            return Light("directional", tuple(-d / np.linalg.norm(d)))
    if "env" in meta:
        env = np.asarray(meta["env"], np.float64).reshape(-1)
        if env.size >= 12 and env.size % 3 == 0 and np.all(np.isfinite(env)):
            c = env.reshape(-1, 3) @ _LUMA  # luminance per SH coefficient
            toward = np.array([c[3], c[1], c[2]])  # (x, y, z) of the degree-1 band
            n = float(np.linalg.norm(toward))
            if n > 1e-9 * max(1.0, abs(float(c[0]))):
                return Light("directional", tuple(-toward / n))
    raise ValueError("light: 'fitted' needs a field fitted with the lights hidden (npr-mi fit "
                     "--hide-lights); this field has no fitted sun or directional environment")
