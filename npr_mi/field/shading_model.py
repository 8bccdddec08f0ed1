"""The forward model of a field fit: what radiance a volume sample sends towards the camera.

Two kinds:

``shaded`` (inverse rendering)
    ``c = ρ · (Σ_k E_k max(n·l_k, 0) V_k / π + L_a + E_sh(n) / π) + Σ_k f_s(n, l_k, ω_o; r) E_k max(n·l_k, 0) V_k``
    with albedo ρ, normals ``n = −∇σ/|∇σ|`` (central differences of the
    trilinear σ grid) or, once a ``normal`` grid parameter is set, the normalised
    trilinear lookup of that learned grid (the normal-refinement stage), the dataset's lights ``k`` (directional irradiance or point
    intensity / r²) shadowed by the transmittance ``V_k`` toward the light (a grid,
    refreshed from the current σ), constant ambient radiance ``L_a`` (casts no
    shadow, so no shadow grid), an optional SH environment ``E_sh`` for unknown
    lights and a GGX specular lobe ``f_s`` driven by the roughness grid ``r`` with a
    fixed Fresnel ``F0`` (only when the scene is not diffuse-only).
``emissive`` (the ReLU-field baseline)
    ``c = max(Σ_k Y_k(ω) c_k, 0)``: density plus spherical-harmonic colour, no light.

Parameters are Dr.Jit tensors, read through ``mi.Texture3f`` (trilinear,
clamped).  Densities are read as ``min(max(σ, 0), σ_max)`` so NaN, negative or
infinite texels give finite samples.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..jit import safe_normalize
from .sh import sh_basis, sh_count, sh_irradiance

#: Upper clamp of the density read from the grid (keeps σ·δ finite).
SIGMA_MAX = 1e6

GRID_PARAMS = ("sigma", "albedo", "roughness", "sh", "normal")
KINDS = ("shaded", "emissive")


def normalize_lights(lights) -> list[dict]:
    """Validate dataset light descriptions and convert them to the model's form.

    Accepts dicts ``{"type": "directional", "direction", "irradiance"}`` (``direction``
    is the direction the light travels, as in Mitsuba), ``{"type": "point",
    "position", "intensity"}`` and ``{"type": "constant", "radiance"}``.  Returns
    dicts with ``l`` (unit vector toward the light), ``E``, ``position``, ``I``,
    ``L`` as numpy arrays.
    """
    out = []
    for i, L in enumerate(lights or []):
        if not isinstance(L, dict) or "type" not in L:
            raise ValueError(f"lights[{i}]: expected a dict with a 'type', got {L!r}")
        t = L["type"]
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
        elif t in ("constant", "ambient"):
            R = np.broadcast_to(np.asarray(L.get("radiance", 1.0), np.float64), (3,)).copy()
            out.append({"type": "constant", "L": R})
        else:
            raise ValueError(f"lights[{i}].type: unsupported light type {t!r}")
    return out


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
    k = 0.5 * a
    G = (nl / (nl * (1.0 - k) + k)) * (nv / (nv * (1.0 - k) + k))
    vh = dr.clip(dr.dot(wo, h), 0.0, 1.0)
    F = f0 + (1.0 - f0) * dr.power(1.0 - vh, 5.0)
    return D * G * F / (4.0 * nl * nv)


class ShadingModel:
    """Parameters and per-sample forward model of a fit.

    Parameters
    ----------
    bbox_min, bbox_max : (3,) array
        Box of the grids.
    lights : list of dict
        Dataset lights (see :func:`normalize_lights`); empty means unknown lights,
        which are then modelled by an SH environment (``env``) and optionally a
        directional ``sun``.
    kind : {'shaded', 'emissive'}
    specular : bool
        Use the roughness grid and the GGX lobe.
    f0 : float
        Fresnel reflectance at normal incidence of the lobe.
    sh_degree : int
        Degree of the SH environment (unknown lights) or of the emissive colour.
    fit_sun : bool
        With unknown lights, add one fitted directional light.
    background : (3,) floats
        Radiance behind the volume.
    """

    def __init__(self, bbox_min, bbox_max, lights=(), kind: str = "shaded", specular: bool = False,
                 f0: float = 0.04, sh_degree: int = 2, fit_sun: bool = True,
                 background=(1.0, 1.0, 1.0)):
        if kind not in KINDS:
            raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")
        self.bbox_min = np.asarray(bbox_min, np.float64).reshape(3)
        self.bbox_max = np.asarray(bbox_max, np.float64).reshape(3)
        if not np.all(self.bbox_max > self.bbox_min):
            raise ValueError(f"bbox: max {self.bbox_max} must exceed min {self.bbox_min}")
        self.kind = kind
        self.lights = normalize_lights(lights)
        self.unknown_lights = kind == "shaded" and len(self.lights) == 0
        self.specular = bool(specular) and kind == "shaded"
        self.f0 = float(f0)
        self.sh_degree = int(sh_degree)
        sh_count(self.sh_degree)
        self.fit_sun = bool(fit_sun) and self.unknown_lights
        self.background = tuple(float(b) for b in background)
        self.params: dict = {}
        self._tex: dict = {}
        self.shadow: dict = {}  # light index (or 'sun') -> mi.Texture3f of transmittance
        self.shadow_offset = 1.5  # voxels along n at which shadows are looked up
        self.ambient_occlusion = False  # occlusion grid for the constant ambient (off: no march)
        self.use_normal_grid = False  # shade with the ``normal`` grid parameter instead of −∇σ

    # --- parameters -------------------------------------------------------
    @property
    def resolution(self) -> int:
        return int(self.params["sigma"].shape[0])

    @property
    def voxel_size(self) -> np.ndarray:
        z, y, x = self.params["sigma"].shape[:3]
        return (self.bbox_max - self.bbox_min) / np.array([x, y, z], np.float64)

    def set_param(self, name: str, value) -> None:
        """Set parameter ``name`` (a ``mi.TensorXf`` grid or a ``mi.Float`` vector)."""
        self.params[name] = value
        if name in GRID_PARAMS:
            self._tex[name] = mi.Texture3f(value, use_accel=False,
                                           filter_mode=dr.FilterMode.Linear,
                                           wrap_mode=dr.WrapMode.Clamp)

    def set_params(self, params: dict) -> None:
        for k, v in params.items():
            self.set_param(k, v)

    def needed_params(self) -> tuple:
        """Names of the parameters this model reads."""
        if self.kind == "emissive":
            return ("sigma", "sh")
        names = ["sigma", "albedo"]
        if self.use_normal_grid:
            names.append("normal")
        if self.specular:
            names.append("roughness")
        if self.unknown_lights:
            names.append("env")
            if self.fit_sun:
                names += ["sun_dir", "sun_E"]
        return tuple(names)

    # --- lookups ------------------------------------------------------------
    def to_local(self, p):
        lo = mi.ScalarPoint3f(self.bbox_min.tolist())
        ext = mi.ScalarVector3f((self.bbox_max - self.bbox_min).tolist())
        return (p - lo) / ext

    def sigma_local(self, u, active=True):
        """Clamped density at local coordinates ``u``."""
        v = self._tex["sigma"].eval(u, active=active)[0]
        return dr.minimum(dr.fmax(v, 0.0), SIGMA_MAX)

    def normal_local(self, u, wo, active=True):
        """Unit normal at local coordinates ``u``; ``wo`` where it is undefined.

        The ``normal`` grid parameter when :attr:`use_normal_grid` is set (trilinear, then
        normalised), else −∇σ/|∇σ| by central differences of the trilinear σ.
        """
        if self.use_normal_grid:
            v = self._tex["normal"].eval(u, active=active)
            n, _ = safe_normalize(mi.Vector3f(v[0], v[1], v[2]), wo)
            return n
        return self.gradient_normal_local(u, wo, active)

    def gradient_normal_local(self, u, wo, active=True):
        """Unit normal −∇σ/|∇σ| by central differences; ``wo`` where ∇σ vanishes."""
        vs = self.voxel_size
        ext = self.bbox_max - self.bbox_min
        g = []
        for a in range(3):
            h = [0.0, 0.0, 0.0]
            h[a] = float(vs[a] / ext[a])
            off = mi.ScalarVector3f(h)
            s1 = self.sigma_local(u + off, active)
            s0 = self.sigma_local(u - off, active)
            g.append((s1 - s0) * float(0.5 / vs[a]))
        grad = mi.Vector3f(g[0], g[1], g[2])
        n2 = dr.squared_norm(grad)
        ok = n2 > 1e-12
        n = -grad * dr.rsqrt(dr.fmax(n2, 1e-12))
        return dr.select(ok, n, wo)

    def _param_color(self, name: str, k: int):
        """``mi.Color3f`` of entry k of the flat vector parameter ``name`` (3 per entry)."""
        v = self.params[name]
        idx = mi.UInt32(3 * k)
        return mi.Color3f(dr.gather(mi.Float, v, idx), dr.gather(mi.Float, v, idx + 1),
                          dr.gather(mi.Float, v, idx + 2))

    def _sun(self):
        d = self._param_color("sun_dir", 0)
        l = mi.Vector3f(d[0], d[1], d[2])
        l = l * dr.rsqrt(dr.fmax(dr.squared_norm(l), 1e-12))
        E = dr.fmax(self._param_color("sun_E", 0), 0.0)
        return l, E

    def sample(self, p, wo, active=True, want_normal: bool = True):
        """σ, colour and normal of the samples at world points ``p`` seen from direction ``wo``.

        Returns
        -------
        sigma : mi.Float
        color : mi.Color3f
        normal : mi.Vector3f or None
        """
        u = self.to_local(p)
        sigma = self.sigma_local(u, active)
        if self.kind == "emissive":
            c = self._tex["sh"].eval(u, active=active)
            K = sh_count(self.sh_degree)
            Y = sh_basis(-wo, self.sh_degree)
            col = [None, None, None]
            for k in range(K):
                for ch in range(3):
                    t = c[3 * k + ch] * Y[k]
                    col[ch] = t if col[ch] is None else col[ch] + t
            return sigma, dr.fmax(mi.Color3f(col[0], col[1], col[2]), 0.0), None

        n = self.normal_local(u, wo, active)
        a = self._tex["albedo"].eval(u, active=active)
        rho = dr.clip(mi.Color3f(a[0], a[1], a[2]), 0.0, 1.0)
        rough = None
        if self.specular:
            rough = dr.clip(self._tex["roughness"].eval(u, active=active)[0], 0.0, 1.0)
        irr = mi.Color3f(0.0)
        amb = mi.Color3f(0.0)
        spec = mi.Color3f(0.0)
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
        if self.unknown_lights:
            K = sh_count(self.sh_degree)
            coeffs = [self._param_color("env", k) for k in range(K)]
            irr += dr.fmax(sh_irradiance(coeffs, n, self.sh_degree), 0.0)
            if self.fit_sun:
                l, E = self._sun()
                direct.append(("sun", l, E))
        u_sh = None
        if any(key in self.shadow for key, _, _ in direct) or "ao" in self.shadow:
            # Look the light's transmittance up outside the density shell of the sample
            # itself: inside the shell the path to the light crosses the same optical
            # depth the camera ray did (~1), which would darken every lit surface.
            u_sh = self.to_local(p + n * (self.shadow_offset * float(np.min(self.voxel_size))))
        for key, l, E in direct:
            cos = dr.fmax(dr.dot(n, l), 0.0)
            V = self.shadow[key].eval(u_sh, active=active)[0] if key in self.shadow else 1.0
            e = E * (cos * V)
            irr += e
            if self.specular:
                spec += ggx_specular(n, l, wo, rough, self.f0) * e
        if "ao" in self.shadow:
            amb = amb * self.shadow["ao"].eval(u_sh, active=active)[0]
        col = rho * (irr * (1.0 / math.pi) + amb) + spec
        return sigma, col, n

    # --- shadows ------------------------------------------------------------
    def shadow_keys(self) -> list:
        """Lights that cast shadows (constant ambient does not, so it gets no grid)."""
        keys = [i for i, L in enumerate(self.lights) if L["type"] in ("directional", "point")]
        if self.fit_sun:
            keys.append("sun")
        return keys

    def refresh_shadows(self, res: int = 64) -> float:
        """Recompute the light-transmittance grids from the current σ (no gradients).

        Returns the wall seconds spent.
        """
        import time

        t0 = time.perf_counter()
        self.shadow = {}
        keys = self.shadow_keys() if self.kind == "shaded" else []
        want_ao = self.kind == "shaded" and self.ambient_occlusion and any(
            L["type"] == "constant" for L in self.lights)
        if not keys and not want_ao:
            return 0.0
        R = int(min(res, self.resolution))
        with dr.suspend_grad():
            lo, ext = self.bbox_min, self.bbox_max - self.bbox_min
            ax = [lo[a] + (np.arange(R) + 0.5) / R * ext[a] for a in range(3)]
            zz, yy, xx = np.meshgrid(ax[2], ax[1], ax[0], indexing="ij")
            p = mi.Point3f(mi.Float(xx.ravel()), mi.Float(yy.ravel()), mi.Float(zz.ravel()))
            step = float(np.min(self.voxel_size))
            for key in keys:
                if key == "sun":
                    l, _ = self._sun()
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
                self.shadow[key] = self._grid_texture(T, R)
            if want_ao:
                # mean transmittance over a Fibonacci sphere of directions; a point on an
                # unoccluded flat surface sees half of them, hence the factor 2
                K = 16
                i = np.arange(K) + 0.5
                zc = 1.0 - 2.0 * i / K
                ph = np.pi * (1.0 + 5.0 ** 0.5) * i
                rc = np.sqrt(1.0 - zc * zc)
                V = mi.Float(0.0)
                for k in range(K):
                    l = mi.Vector3f(float(rc[k] * np.cos(ph[k])), float(zc[k]), float(rc[k] * np.sin(ph[k])))
                    V += self._transmittance(p, l, mi.Float(np.inf), step)
                self.shadow["ao"] = self._grid_texture(dr.minimum(V * (2.0 / K), 1.0), R)
        return time.perf_counter() - t0

    @staticmethod
    def _grid_texture(values, R: int):
        dr.eval(values)
        return mi.Texture3f(mi.TensorXf(values, shape=(R, R, R, 1)), use_accel=False,
                            filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)

    @dr.syntax
    def _transmittance(self, p, l, tmax, step: float):
        bbox = mi.ScalarBoundingBox3f(self.bbox_min.tolist(), self.bbox_max.tolist())
        _, _, t1 = bbox.ray_intersect(mi.Ray3f(p, l))
        t1 = dr.minimum(t1, tmax)
        t = mi.Float(step)
        tau = mi.Float(0.0)
        active = t < t1
        while active:
            s = self.sigma_local(self.to_local(p + l * t), active)
            tau += s * step
            t += step
            active &= (t < t1) & (tau < 30.0)
        return dr.exp(-dr.minimum(tau, 80.0))
