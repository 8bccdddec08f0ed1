"""The shading state of a :class:`~npr_mi.field.grid.Field`: what radiance a sample sends to the camera.

``c = ρ · (Σ_k E_k max(n·l_k, 0) V_k / π + (L_a + E_sh(n) / π) A + L_1) + Σ_k f_s(n, l_k, ω_o; r) E_k max(n·l_k, 0) V_k
+ E_s(n·ω_o, r) (L_a + L_sh(ω_r)) A``

with albedo ρ, σ, roughness ``r`` and (in the refinement stage) the normal grid all
read through the field's own queries (:meth:`Field.eval_sigma` and friends: one
sampling rule, one σ sanitiser); normals ``n`` either by central differences of σ
(:func:`npr_mi.field.normals.central_difference_normal`) or, once
:attr:`ShadingModel.use_normal_grid` is set, the normalised trilinear lookup of the
field's normal grid — past a ray's entry into the surface (its opacity reaching
:attr:`ShadingModel.normal_opacity`), the grid's normal at the entry, as the normal AOV
reads it (:mod:`npr_mi.field.march`; the ``field_fit`` integrator carries it along the ray);
the dataset's lights ``k`` (directional irradiance or point
intensity / r², see :func:`normalize_lights`) shadowed by the transmittance ``V_k``
toward the light (a grid, refreshed from the current σ); constant ambient radiance
``L_a`` and, for unknown lights, an SH environment ``E_sh`` and a fitted sun (at infinity, or
with :attr:`ShadingModel.sun_distance` a point light as near as its fitted nearness puts it,
:meth:`ShadingModel.sun_light`), the environment and the ambient seen past the
field with the cosine-weighted visibility ``A`` when :attr:`ShadingModel.ambient_occlusion` is
set (else ``A = 1``); the light of one bounce off the field's own surface ``L_1`` when
:attr:`ShadingModel.interreflection` is set (else 0; both grids of
:mod:`npr_mi.field.transport`, see :meth:`ShadingModel.refresh_shadows`); and a GGX specular
lobe ``f_s`` with a fixed Fresnel ``F0`` (only when the scene is not diffuse-only;
``f_s max(n·l, 0)`` is bounded by :data:`SPEC_COS_MAX`); with :attr:`ShadingModel.env_specular`
the same lobe reflects the ambient and the environment's radiance ``L_sh`` from the mirror
direction ``ω_r`` of ``ω_o``, weighted by its directional albedo ``E_s`` (:func:`ggx_env_albedo_table`)
and seen past the field with the same ``A``.

The fit optimises the field's grids through :meth:`Field.bind` (Dr.Jit tensors) and
the light parameters held here; a fitted field carries this state in its ``meta``
(lights, environment, background), from which :meth:`ShadingModel.from_field`
rebuilds it.  :func:`render_rgb` renders the shaded field with the ``field_fit``
integrator.
"""
from __future__ import annotations

import functools
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..jit import aligned, constant, safe_normalize, upload
from ..shading.lights import MODEL_LIGHT_TYPES, SUN_NEAR_MAX, fitted_sun_light, model_lights
from .grid import Field, cell_centers, grid_shape, ray_box
from .normals import central_difference_normal, smoothed_normals
from .sh import sh_count, sh_irradiance, sh_radiance
from .transport import ambient_transport, extend_inward, surface_shell

#: Upper bound of the specular lobe times the cosine, ``f_s(n, l, ω_o) max(n·l, 0)``: near
#: roughness 0 and at grazing angles the GGX peak reaches ~1e6, so that a rare sample whose
#: half vector meets the normal (a moving fitted sun, a voxel left at roughness 0) would
#: send an unbounded colour to its ray.  The peak at roughness 0.2 (normal incidence) is ~2.
SPEC_COS_MAX = 8.0

#: Texels per side of :func:`ggx_env_albedo_table`.
ENV_ALBEDO_SIZE = 32

#: The light parameters of unknown lights (flat ``mi.Float`` vectors).
LIGHT_PARAMS = ("env", "sun_dir", "sun_E", "sun_near")

#: Field grids a model's parameters may bind (everything else is a light parameter).
GRID_PARAMS = ("sigma", "albedo", "roughness", "normal", "band_sigma", "band_albedo", "band_normal")


def normalize_lights(lights) -> list[dict]:
    """Validate dataset light descriptions and convert them to the model's form.

    Accepts dicts ``{"type": "directional", "direction", "irradiance"}`` (``direction``
    is the direction the light travels, as in Mitsuba), ``{"type": "point",
    "position", "intensity"}`` and ``{"type": "constant", "radiance"}`` (the types of
    :data:`npr_mi.shading.lights.MODEL_LIGHT_TYPES`; ``ambient`` is read as
    ``constant``).  Returns dicts with ``l`` (unit vector toward the light), ``E``,
    ``position``, ``I``, ``L`` as numpy arrays.
    """
    out = []
    for i, L in enumerate(lights or []):
        if not isinstance(L, dict) or "type" not in L:
            raise ValueError(f"lights[{i}]: expected a dict with a 'type', got {L!r}")
        t = "constant" if L["type"] == "ambient" else L["type"]
        if t not in MODEL_LIGHT_TYPES:
            raise ValueError(f"lights[{i}].type: unsupported light type {L['type']!r}")
        if t == "directional":
            d = np.asarray(L["direction"], np.float64).reshape(3)
            n = np.linalg.norm(d)
            if not np.isfinite(n) or n < 1e-12:
                raise ValueError(f"lights[{i}].direction: must be a non-zero vector, got {d}")
            E = np.broadcast_to(np.asarray(L.get("irradiance", 1.0), np.float64), (3,)).copy()
            out.append({"type": t, "l": -d / n, "E": E})
        elif t == "point":
            pos = np.asarray(L["position"], np.float64).reshape(3)
            I = np.broadcast_to(np.asarray(L.get("intensity", 1.0), np.float64), (3,)).copy()
            out.append({"type": t, "position": pos, "I": I})
        else:
            R = np.broadcast_to(np.asarray(L.get("radiance", 1.0), np.float64), (3,)).copy()
            out.append({"type": "constant", "L": R})
    return out


def smith_schlick_g(nl, nv, a):
    """Smith–Schlick masking–shadowing ``G`` of the GGX lobe (``k = α / 2``), for cosines
    ``nl``, ``nv`` already clamped to ``(0, 1]``; plain arithmetic (numpy or Dr.Jit)."""
    k = 0.5 * a
    return (nl / (nl * (1.0 - k) + k)) * (nv / (nv * (1.0 - k) + k))


def schlick_fresnel(vh, f0):
    """Schlick's Fresnel ``F0 + (1 − F0)(1 − ω·h)⁵`` for ``vh`` in ``[0, 1]`` (numpy or Dr.Jit)."""
    return f0 + (1.0 - f0) * (1.0 - vh) ** 5


def ggx_specular(n, l, wo, rough, f0: float):
    """GGX microfacet BRDF (Smith–Schlick G, Schlick F) times nothing else; scalars in Dr.Jit.

    Returns ``D G F / (4 (n·l)(n·ω_o))`` with roughness ``r`` mapped to ``α = r²``.
    """
    h = l + wo
    h = h * dr.rsqrt(dr.fmax(dr.squared_norm(h), 1e-12))
    a = dr.fmax(rough * rough, 2e-3)
    a2 = a * a
    nh = dr.clip(dr.dot(n, h), 0.0, 1.0)
    nl = dr.clip(dr.dot(n, l), 1e-4, 1.0)
    nv = dr.clip(dr.dot(n, wo), 1e-4, 1.0)
    den = nh * nh * (a2 - 1.0) + 1.0
    D = a2 / (math.pi * den * den)
    G = smith_schlick_g(nl, nv, a)
    vh = dr.clip(dr.dot(wo, h), 0.0, 1.0)
    F = schlick_fresnel(vh, f0)
    return D * G * F / (4.0 * nl * nv)


@functools.lru_cache(maxsize=8)
def ggx_env_albedo_table(f0: float, size: int = ENV_ALBEDO_SIZE, samples: int = 48) -> np.ndarray:
    """Directional albedo ``E_s(μ_o, r) = ∫ f_s(n, l, ω_o; r) max(n·l, 0) dl`` of :func:`ggx_specular`.

    The fraction of a uniform environment's radiance that the GGX lobe reflects toward ``ω_o``:
    the specular part of the light a glossy surface sends back from an ambient or an environment
    (split-sum image-based lighting, with the lobe's own D, G and F).  A ``(size, size)`` table,
    rows ``r`` and columns ``μ_o = n·ω_o`` at the texel centres ``(i + ½) / size``, integrated by
    sampling half vectors from ``D(h) (n·h)`` on a ``samples × samples`` stratified grid
    (deterministic): ``E_s ≈ mean F G (ω_o·h) / ((n·h)(n·ω_o))`` over the reflected directions
    above the surface.  Values in ``[0, 1]``.
    """
    if not 0.0 <= f0 <= 1.0:
        raise ValueError(f"f0: expected a value in [0, 1], got {f0}")
    t = (np.arange(size) + 0.5) / size
    u = (np.arange(samples) + 0.5) / samples
    U, V = np.meshgrid(u, u, indexing="ij")
    U, V = U.ravel(), V.ravel()
    out = np.zeros((size, size))
    for i, r in enumerate(t):
        a = max(r * r, 2e-3)
        a2 = a * a
        ch = np.sqrt((1.0 - U) / (1.0 + (a2 - 1.0) * U))  # cos θ_h ~ D(h)(n·h)
        sh = np.sqrt(np.maximum(1.0 - ch * ch, 0.0))
        phi = 2.0 * np.pi * V
        h = np.stack([sh * np.cos(phi), sh * np.sin(phi), ch], -1)
        mu = t[:, None]                                   # (μ, samples)
        vh = h[None, :, 0] * np.sqrt(1.0 - mu * mu) + h[None, :, 2] * mu   # ω_o · h
        nl = 2.0 * vh * h[None, :, 2] - mu                # n · l of the mirror of ω_o about h
        # f_s (n·l) / pdf(l) with l drawn from D: D cancels, F G (ω_o·h) / ((n·h)(n·ω_o)) is left
        G = smith_schlick_g(np.clip(nl, 1e-4, 1.0), mu, a)
        F = schlick_fresnel(np.clip(vh, 0.0, 1.0), f0)
        w = np.where((nl > 0.0) & (vh > 0.0), F * G * vh / (ch[None, :] * mu), 0.0)
        out[i] = w.mean(axis=1)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


class ShadingModel:
    """Lights, light parameters and shadow grids of a field, and its per-sample forward model.

    Parameters
    ----------
    field : Field
        The grids (bind Dr.Jit tensors with :meth:`set_params` to optimise them).
    lights : list of dict
        Dataset lights (see :func:`normalize_lights`); empty means unknown lights,
        which are then modelled by an SH environment (``env``) and optionally a
        directional ``sun``.
    specular : bool
        Use the roughness grid and the GGX lobe.
    f0 : float
        Fresnel reflectance at normal incidence of the lobe.
    sh_degree : int
        Degree of the SH environment (unknown lights).
    fit_sun : bool
        With unknown lights, add one fitted directional light.
    sun_distance : bool
        With the fitted sun: let it come near, as a point light (parameter ``sun_near``,
        ``u = R / d`` for a light at distance ``d`` from the box's centre, ``R`` half the box's
        diagonal; 0 is a sun at infinity, see :meth:`sun_light`).
    background : (3,) floats
        Radiance behind the volume.
    """

    def __init__(self, field: Field, lights=(), specular: bool = False, f0: float = 0.04,
                 sh_degree: int = 2, fit_sun: bool = True, background=(1.0, 1.0, 1.0),
                 sun_distance: bool = False):
        if not isinstance(field, Field):
            raise ValueError(f"field: expected a Field, got {type(field).__name__}")
        self.field = field
        self.lights = normalize_lights(lights)
        self.unknown_lights = len(self.lights) == 0
        self.specular = bool(specular)
        self.f0 = float(f0)
        self.sh_degree = int(sh_degree)
        sh_count(self.sh_degree)
        self.fit_sun = bool(fit_sun) and self.unknown_lights
        self.sun_distance = bool(sun_distance) and self.fit_sun
        self.background = tuple(float(b) for b in background)
        self.params: dict = {}
        self.shadow: dict = {}  # light index or 'sun' -> transmittance; 'ao', 'indirect' -> A, L_1 (mi.Texture3f)
        self.shadow_offset = 1.5  # voxels along n at which shadows are looked up
        self.ambient_occlusion = False  # occlusion grid for the ambient (off: no march)
        self.interreflection = False  # one-bounce grid (off: no march)
        self.transport_directions = 32  # gathering directions per point of those grids
        self.transport_points = 0  # lattice points the last refresh of those grids marched
        self.transport_res = 128  # their lattice's voxels along the box's largest side, at most
        self.use_normal_grid = False  # shade with the field's normal grid instead of −∇σ
        #: With the normal grid: samples past the ray's entry into the surface (its opacity
        #: reaching this level) are shaded with the normal read there (0: each with its own).
        self.normal_opacity = 0.0
        #: With the specular lobe: also reflect the ambient and the environment through it
        #: (``E_s(n·ω_o, r) L(ω_r) A``, see :func:`ggx_env_albedo_table`; off: the lobe reflects
        #: the direct lights only, as fields fitted before it shade).
        self.env_specular = False

    @classmethod
    def from_field(cls, field: Field, lights=None, background=None) -> "ShadingModel":
        """The shading state a fitted field carries in its ``meta``.

        ``lights`` (e.g. a dataset's) replace the lights the fit used when the model can
        shade with all of them (:func:`npr_mi.shading.lights.model_lights`); otherwise the
        field's own lights (its fitted environment when the fit had unknown lights) stay.
        """
        m = field.meta or {}
        if lights is not None:
            lights = model_lights(lights)
        lights = m.get("lights", []) if lights is None else lights
        bg = m.get("background", (1.0, 1.0, 1.0)) if background is None else background
        cfg = m.get("fit_config", {}) or {}
        model = cls(field, lights, specular=field.roughness is not None, f0=m.get("fixed_f0", 0.04),
                    sh_degree=m.get("sh_degree", 2), fit_sun="sun_dir" in m, background=bg,
                    sun_distance="sun_near" in m)
        model.ambient_occlusion = bool(cfg.get("ambient_occlusion", False))
        model.interreflection = bool(cfg.get("interreflection", False))
        model.transport_directions = int(cfg.get("transport_directions", 32))
        model.transport_res = int(cfg.get("transport_res", 128))
        model.use_normal_grid = shades_with_normal_grid(field)
        model.normal_opacity = shading_normal_opacity(cfg)
        model.env_specular = bool(cfg.get("env_specular", False))
        missing = [k for k in LIGHT_PARAMS if k in model.needed_params() and k not in m]
        if missing:
            raise ValueError("lights: the field has no fitted lights and none were given "
                             "(use a dataset with lights.json, or fit with the lights hidden)")
        model.set_params({k: upload(m[k]) for k in LIGHT_PARAMS
                          if k in m and k in model.needed_params()})
        model.refresh_shadows(int(cfg.get("light_grid_res", 64)))
        return model

    # --- parameters -------------------------------------------------------
    @property
    def resolution(self) -> int:
        """σ's voxels along the box's largest side."""
        return int(max(self.field.sigma.shape))

    @property
    def voxel_size(self) -> np.ndarray:
        """The dense grid's voxels: march steps and offsets (a band refines σ between the samples
        of the same lattice of steps, see :mod:`npr_mi.fit.loop`)."""
        return self.field.voxel_size

    @property
    def bbox_min(self) -> np.ndarray:
        return self.field.bbox_min

    @property
    def bbox_max(self) -> np.ndarray:
        return self.field.bbox_max

    def set_param(self, name: str, value, sanitized: bool = False) -> None:
        """Set parameter ``name``: a field grid (``mi.TensorXf`` ``(Z, Y, X, C)``, bound to the
        field, see :meth:`Field.bind` for ``sanitized``) or a light parameter (``mi.Float``
        vector: ``env``, ``sun_dir``, ``sun_E``, ``sun_near``)."""
        self.params[name] = value
        if name in GRID_PARAMS:
            self.field.bind(name, value, sanitized=sanitized)

    def set_params(self, params: dict, sanitized: bool = False) -> None:
        for k, v in params.items():
            self.set_param(k, v, sanitized=sanitized)

    def needed_params(self) -> tuple:
        """Names of the parameters this model reads."""
        names = ["sigma", "albedo"]
        if self.use_normal_grid:
            names.append("normal")
        if self.specular:
            names.append("roughness")
        if self.unknown_lights:
            names.append("env")
            if self.fit_sun:
                names += ["sun_dir", "sun_E"]
            if self.sun_distance:
                names.append("sun_near")
        return tuple(names)

    # --- lookups ------------------------------------------------------------
    def normal(self, p, wo, active=True):
        """Unit normal at world points ``p``; ``wo`` where it is undefined.

        The field's normal grid when :attr:`use_normal_grid` is set (trilinear, then
        normalised), else −∇σ/|∇σ| by central differences of σ.
        """
        if self.use_normal_grid:
            n, _ = safe_normalize(self.field.eval_normal_grid(p, active), wo)
            return n
        return central_difference_normal(self.field, p, wo, active)

    def _param_color(self, name: str, k: int):
        """``mi.Color3f`` of entry k of the flat vector parameter ``name`` (3 per entry)."""
        v = self.params[name]
        idx = mi.UInt32(3 * k)
        return mi.Color3f(dr.gather(mi.Float, v, idx), dr.gather(mi.Float, v, idx + 1),
                          dr.gather(mi.Float, v, idx + 2))

    def _sun(self, p=None):
        """The fitted sun's direction ``l`` and irradiance ``E`` at world points ``p`` (at the
        box's centre, or everywhere for a sun at infinity, when ``p`` is None), see
        :meth:`sun_light`."""
        d = self._param_color("sun_dir", 0)
        w = mi.Vector3f(d[0], d[1], d[2])
        w = w * dr.rsqrt(dr.fmax(dr.squared_norm(w), 1e-12))
        E = dr.fmax(self._param_color("sun_E", 0), 0.0)
        if not self.sun_distance or p is None:
            return w, E
        # u as set (the fit projects it onto [0, SUN_NEAR_MAX] after each step; a clamp here
        # would stop its gradient at u = 0, where every fit starts)
        u = dr.gather(mi.Float, self.params["sun_near"], mi.UInt32(0))
        c = 0.5 * (self.bbox_min + self.bbox_max)
        R = 0.5 * float(np.linalg.norm(self.bbox_max - self.bbox_min))
        # (light − p) / d = ω − u (p − c) / R: finite at u = 0 (the sun), |v| ≥ 1 − u inside the box
        v = w - (u / R) * (mi.Vector3f(p) - mi.Vector3f(c.tolist()))
        r2 = dr.fmax(dr.squared_norm(v), (1.0 - SUN_NEAR_MAX) ** 2)
        return v * dr.rsqrt(r2), E / r2

    def sun_light(self) -> dict | None:
        """The fitted sun as a dataset light dict: ``directional`` (``direction`` it travels,
        ``irradiance``) at infinity, else ``point`` (``position`` ``c + ω R / u``,
        ``intensity`` ``E (R / u)²``: irradiance ``E`` at the box's centre ``c``); None
        without a fitted sun."""
        if not self.fit_sun:
            return None
        keys = ("sun_dir", "sun_E") + (("sun_near",) if self.sun_distance else ())
        return fitted_sun_light({k: np.array(self.params[k]) for k in keys}, self.bbox_min, self.bbox_max)

    def sample(self, p, wo, active=True, normal=None, given=None):
        """σ, colour and normal of the samples at world points ``p`` seen from direction ``wo``.

        ``normal`` and the mask ``given`` (normal grid only): where ``given``, the samples are
        shaded with ``normal`` instead of the grid's own (which is then not read).

        Returns
        -------
        sigma : mi.Float
        color : mi.Color3f
        normal : mi.Vector3f or None
        """
        f = self.field
        if self.use_normal_grid:
            sigma = f.eval_sigma(p, active)
            if normal is None:
                n = self.normal(p, wo, active)
            else:
                n = dr.select(given, normal, self.normal(p, wo, mi.Bool(active) & ~given))
        else:  # σ and its central differences from one stencil
            sigma, grad = f.eval_sigma_central(p, active)
            n = central_difference_normal(f, p, wo, active, grad=grad)
        rho = f.eval_albedo(p, active)
        rough = f.eval_roughness(p, active) if self.specular else None
        env_spec = self.specular and self.env_specular
        diffuse, direct, ambient = self._lighting(p, n, active, wo=wo if env_spec else None)
        spec = mi.Color3f(0.0)
        if self.specular:
            for l, EV, cos in direct:
                spec += dr.minimum(ggx_specular(n, l, wo, rough, self.f0) * cos, SPEC_COS_MAX) * EV
        if env_spec:
            spec += self.env_albedo(dr.dot(n, wo), rough) * ambient
        col = rho * diffuse + spec
        return sigma, col, n

    def diffuse_light(self, p, n, active=True):
        """``D(p, n) = Σ_k E_k max(n·l_k, 0) V_k / π + L_a + E_sh(n) / π``: the light the albedo
        multiplies at world points ``p`` with normals ``n`` (the colour of a sample is
        ``ρ D + specular``), lights, environment and shadows as in :meth:`sample`."""
        return self._lighting(p, n, active)[0]

    def env_albedo(self, mu, rough):
        """:func:`ggx_env_albedo_table` of the lobe's ``F0``, bilinear at ``μ_o``, ``r`` (clamped to
        the texel centres at the edges): four gathers from a fixed table (:func:`npr_mi.jit.constant`,
        which a frozen fit step receives as an input)."""
        f0 = round(self.f0, 6)
        table = constant(("ggx_env_albedo", f0), lambda: ggx_env_albedo_table(f0).ravel())
        N = ENV_ALBEDO_SIZE
        x = dr.clip(mu * N - 0.5, 0.0, N - 1.0)
        y = dr.clip(rough * N - 0.5, 0.0, N - 1.0)
        x0, y0 = dr.minimum(mi.UInt32(x), N - 2), dr.minimum(mi.UInt32(y), N - 2)
        fx, fy = x - mi.Float(x0), y - mi.Float(y0)
        i = y0 * N + x0
        t00, t01 = dr.gather(mi.Float, table, i), dr.gather(mi.Float, table, i + 1)
        t10, t11 = dr.gather(mi.Float, table, i + N), dr.gather(mi.Float, table, i + N + 1)
        return dr.lerp(dr.lerp(t00, t01, fx), dr.lerp(t10, t11, fx), fy)

    def _lighting(self, p, n, active=True, wo=None):
        """The diffuse light ``D``, per shadowed direct light ``(l, E V, max(n·l, 0))``, and (with
        ``wo``) the radiance of the ambient and the environment from the mirror direction of ``wo``
        about ``n``, seen past the field as the diffuse ambient is (else 0)."""
        f = self.field
        irr = mi.Color3f(0.0)
        amb = mi.Color3f(0.0)
        direct = []
        for i, L in enumerate(self.lights):
            if L["type"] == "directional":
                l = mi.Vector3f(L["l"].tolist())
                E = mi.Color3f(L["E"].tolist())
            elif L["type"] == "point":
                dv = mi.Point3f(L["position"].tolist()) - p
                r2 = dr.fmax(dr.squared_norm(dv), 1e-8)
                l = dv * dr.rsqrt(r2)
                E = mi.Color3f(L["I"].tolist()) / r2
            else:
                amb += mi.Color3f(L["L"].tolist())
                continue
            direct.append((i, l, E))
        env = None
        if self.unknown_lights:
            K = sh_count(self.sh_degree)
            coeffs = [self._param_color("env", k) for k in range(K)]
            env = dr.fmax(sh_irradiance(coeffs, n, self.sh_degree), 0.0)
            if self.fit_sun:
                l, E = self._sun(p)
                direct.append(("sun", l, E))
        u_sh = None
        if any(key in self.shadow for key, _, _ in direct) or "ao" in self.shadow or "indirect" in self.shadow:
            # Look the light's transmittance up outside the density shell of the sample
            # itself: inside the shell the path to the light crosses the same optical
            # depth the camera ray did (~1), which would darken every lit surface.
            u_sh = f.to_local(p + n * dr.opaque(mi.Float, self.shadow_offset * float(np.min(self.voxel_size))))
        terms = []
        for key, l, E in direct:
            cos = dr.fmax(dr.dot(n, l), 0.0)
            V = self.shadow[key].eval(u_sh, active=active)[0] if key in self.shadow else 1.0
            EV = E * V
            irr += EV * cos
            terms.append((l, EV, cos))
        # the slowly varying transport grids take no gradient through where they are read
        u_tr = dr.detach(u_sh) if u_sh is not None else None
        refl = mi.Color3f(0.0)
        if wo is not None:  # the ambient and the environment toward the mirror direction
            refl = mi.Color3f(amb)
            if self.unknown_lights:
                refl += dr.fmax(sh_radiance(coeffs, 2.0 * dr.dot(n, wo) * n - wo, self.sh_degree), 0.0)
        if "ao" in self.shadow:  # the ambient and the environment, seen past the field
            A = self.shadow["ao"].eval(u_tr, active=active)[0]
            amb = amb * A
            refl = refl * A
            if env is not None:
                env = env * A
        if env is not None:
            irr += env
        if "indirect" in self.shadow:  # the field's own light, one bounce
            L1 = self.shadow["indirect"].eval(u_tr, active=active)
            amb = amb + mi.Color3f(L1[0], L1[1], L1[2])
        return irr * (1.0 / math.pi) + amb, terms, refl

    # --- shadows ------------------------------------------------------------
    def shadow_keys(self) -> list:
        """Lights that cast shadows (constant ambient does not, so it gets no grid)."""
        keys = [i for i, L in enumerate(self.lights) if L["type"] in ("directional", "point")]
        if self.fit_sun:
            keys.append("sun")
        return keys

    def refresh_shadows(self, res: int = 64, transport: bool = True) -> float:
        """Recompute the light-transmittance grids from the current σ (no gradients), at most
        ``res`` voxels along the box's largest side; with ``transport`` also the occlusion and
        one-bounce grids that are switched on (at most :attr:`transport_res`), else those of the
        last refresh stay.

        Returns the wall seconds spent.
        """
        import time

        t0 = time.perf_counter()
        prev = self.shadow
        self.shadow = {} if transport else {k: v for k, v in prev.items() if k in ("ao", "indirect")}
        keys = self.shadow_keys()
        want_ao = self.ambient_occlusion and (self.unknown_lights or any(
            L["type"] == "constant" for L in self.lights))
        transport = transport and (want_ao or self.interreflection)
        if not keys and not transport:
            return 0.0
        # the grids' voxels are about σ's, res at most along the box's largest side
        shape = self.field.sigma.shape if res >= self.resolution else grid_shape(self.bbox_min, self.bbox_max, res)
        with dr.suspend_grad():
            c = cell_centers(self.bbox_min, self.bbox_max, shape).reshape(-1, 3)
            p = mi.Point3f(*(mi.Float(aligned(c[:, k], np.float32)) for k in range(3)))
            step = float(np.min(self.field.voxel_size))  # the dense grid's voxels (shadows are coarse)
            for key in keys:
                if key == "sun":  # a near sun lies outside the box: the march ends at the box
                    l, _ = self._sun(p)
                    l = mi.Vector3f(dr.detach(l))
                    tmax = mi.Float(np.inf)
                elif self.lights[key]["type"] == "directional":
                    l = mi.Vector3f(self.lights[key]["l"].tolist())
                    tmax = mi.Float(np.inf)
                else:
                    dv = mi.Point3f(self.lights[key]["position"].tolist()) - p
                    tmax = dr.norm(dv)
                    l = dv / dr.fmax(tmax, 1e-8)
                T = self._transmittance(p, l, tmax, step)
                self.shadow[key] = self._grid_texture(T, shape)
            if transport:
                tres = min(int(res), int(self.transport_res))
                tshape = shape if tres >= max(shape) else grid_shape(self.bbox_min, self.bbox_max, tres)
                if tshape != shape:
                    c = cell_centers(self.bbox_min, self.bbox_max, tshape).reshape(-1, 3)
                    p = mi.Point3f(*(mi.Float(aligned(c[:, k], np.float32)) for k in range(3)))
                self._refresh_transport(tshape, c, p, prev, want_ao)
        return time.perf_counter() - t0

    def _refresh_transport(self, shape, c, p, prev: dict, want_ao: bool) -> None:
        """The ambient-occlusion (``"ao"``) and one-bounce (``"indirect"``) grids of
        :mod:`npr_mi.field.transport` on the shadow lattice ``shape`` (points ``c``, numpy, and
        ``p``), marched at the lattice's points near the surface.  The radiance that bounces
        is the diffuse ``ρ D`` under the new shadow grids and the occlusion of the last refresh
        (``prev``): the light of one bounce, not of two."""
        f = self.field
        h = float(np.min((self.bbox_max - self.bbox_min) / np.asarray(shape[::-1], np.float64)))
        step = float(np.min(self.voxel_size))
        sig = np.array(f.eval_sigma(p), np.float64).reshape(shape)
        alpha = 1.0 - np.exp(-np.minimum(sig * step, 80.0))
        shell, core = surface_shell(alpha)
        idx = np.flatnonzero(shell)
        self.transport_points = int(idx.size)
        A = np.ones(alpha.size, np.float32)
        L1 = np.zeros((A.size, 3), np.float32)
        if idx.size:
            radiance = None
            q = mi.Point3f(*(mi.Float(aligned(c[idx, k], np.float32)) for k in range(3)))
            if self.interreflection:
                # the radiance at the shell's points (a ray stops within the surface's density)
                if "ao" in prev:
                    self.shadow["ao"] = prev["ao"]
                R = f.eval_albedo(q) * self._lighting(q, self.normal(q, mi.Vector3f(0.0, 0.0, 1.0)))[0]
                self.shadow.pop("ao", None)
                Rg = np.zeros((A.size, 3), np.float32)
                Rg[idx] = np.array(dr.ravel(R), np.float32).reshape(-1, 3)
                Rg = extend_inward(Rg.reshape(tuple(shape) + (3,)), core)
                radiance = self._grid_texture(mi.Float(aligned(Rg.reshape(-1), np.float32)), shape, 3)
            # the gathering directions' lobe: the blurred opacity's outward normal (+z where none)
            nv = smoothed_normals(alpha, 1.0, 1.0).reshape(-1, 3)[idx]
            nv[~nv.any(axis=-1)] = (0.0, 0.0, 1.0)
            n = mi.Vector3f(*(mi.Float(aligned(nv[:, k], np.float32)) for k in range(3)))
            a, l1 = ambient_transport(f, q, n, h, self.transport_directions, radiance)
            A[idx] = np.array(a, np.float32)
            L1[idx] = np.array(dr.ravel(l1), np.float32).reshape(-1, 3)
        if want_ao:
            A = extend_inward(A.reshape(shape), core)
            self.shadow["ao"] = self._grid_texture(mi.Float(aligned(A.reshape(-1), np.float32)), shape)
        if self.interreflection:
            L1 = extend_inward(L1.reshape(tuple(shape) + (3,)), core)
            self.shadow["indirect"] = self._grid_texture(mi.Float(aligned(L1.reshape(-1), np.float32)), shape, 3)

    @staticmethod
    def _grid_texture(values, shape, channels: int = 1):
        """A linear, clamped texture over the box of the lattice ``shape`` holding ``values``
        (an ``mi.Float`` of ``channels`` per point, or an ``mi.Color3f`` for three)."""
        if isinstance(values, mi.Color3f):
            values = dr.ravel(values)
        dr.eval(values)
        return mi.Texture3f(mi.TensorXf(values, shape=tuple(int(n) for n in shape) + (int(channels),)),
                            use_accel=False, filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)

    @dr.syntax
    def _transmittance(self, p, l, tmax, step: float):
        _, t1, _ = ray_box(self.bbox_min, self.bbox_max, p, l)
        t1 = dr.minimum(t1, tmax)
        t = mi.Float(step)
        tau = mi.Float(0.0)
        active = t < t1
        while active:
            s = self.field.eval_sigma(p + l * t, active)
            tau += s * step
            t += step
            active &= (t < t1) & (tau < 30.0)
        return dr.exp(-dr.minimum(tau, 80.0))


def shading_normal_opacity(cfg) -> float:
    """The :attr:`ShadingModel.normal_opacity` of a fit with config ``cfg`` (a ``FitConfig`` or its
    dict; 0 for configs from before the setting): 0 when the fit learns its normal grid."""
    get = cfg.get if isinstance(cfg, dict) else (lambda k, d=None: getattr(cfg, k, d))
    return 0.0 if float(get("lr_normal", 0.0) or 0.0) > 0 else float(get("normal_opacity", 0.0) or 0.0)


def shades_with_normal_grid(field: Field) -> bool:
    """Whether ``field``'s fit shaded with its normal grid (the refinement stage), so that its
    model renders with that grid rather than with −∇σ."""
    return field.normal is not None and bool((field.meta or {}).get("shaded_with_normal_grid"))


def render_rgb(model: ShadingModel, camera, step_scale: float = 0.75, batch: int = 1 << 18):
    """Render a shaded field from ``camera``: linear RGB over the model's background, and opacity.

    The ``field_fit`` integrator's forward march (the same quadrature as the fit and as
    :func:`npr_mi.field.march.march`), segment midpoints.

    Returns
    -------
    rgb : (H, W, 3) float32
    alpha : (H, W) float32
    """
    integ = mi.load_dict({"type": "field_fit", "step_scale": float(step_scale)})
    integ.model = model
    o, d = camera.rays()
    o, d = o.reshape(-1, 3).astype(np.float32), d.reshape(-1, 3).astype(np.float32)
    n = len(o)
    rgb = np.empty((n, 3), np.float32)
    alpha = np.empty(n, np.float32)
    with dr.suspend_grad():
        for s in range(0, n, batch):
            e = min(n, s + batch)
            f = lambda a: mi.Float(aligned(a))  # noqa: E731
            oo = mi.Point3f(*[f(o[s:e, k]) for k in range(3)])
            dd = mi.Vector3f(*[f(d[s:e, k]) for k in range(3)])
            jit = mi.Float(aligned(np.full(e - s, 0.5, np.float32)))
            L, A = integ.march(dr.ADMode.Primal, oo, dd, jit)
            dr.eval(L, A)
            rgb[s:e] = np.stack([np.asarray(L[k]) for k in range(3)], -1)
            alpha[s:e] = np.asarray(A)
    h, w = camera.height, camera.width
    return rgb.reshape(h, w, 3), alpha.reshape(h, w)
