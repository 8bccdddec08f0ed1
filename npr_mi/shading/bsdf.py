"""The common base of the NPR BSDF plugins (``blinn_phong``, ``specular_only``, ``gooch``, ``toon``).

An NPR BSDF holds an albedo texture, an optional roughness texture and a
style's parameter dataclass.  Its :meth:`~NPRBSDF.npr_shade` evaluates the
style's formula (from :mod:`npr_mi.shading.formulas`) for given N, L, V — the
``npr`` integrator calls it directly, so a pixel equals the formula.

For Mitsuba's stock integrators (``direct``, ``path``, …) the style value ρ
is used as the reflectance of a diffuse-like lobe: ``eval`` returns
ρ·cos θ_o/π on the front side, ``sample`` draws cosine-weighted directions
and returns the weight ρ, ``pdf`` is cos θ_o/π.  That renders sensibly (and
without error) with physical light transport.

Plugin classes derive from variant-specific Mitsuba classes, so the base is
built per variant by :func:`npr_bsdf_base`.
"""
from __future__ import annotations

from dataclasses import fields, replace

import drjit as dr
import mitsuba as mi

from .formulas import as_jit, resolve_style

_BASES: dict = {}


def params_from_props(params_cls, props, plugin: str, base=None):
    """A validated parameter dataclass from Mitsuba properties (one property per field).

    Tuple fields (toon ``thresholds``, ``levels``) are read from a string of
    numbers separated by commas or spaces, or a single number.  A bad value
    raises ``ValueError("<plugin>: <field>: ...")``.
    """
    base = base if base is not None else params_cls()
    kw = {}
    for f in fields(params_cls):
        if f.name not in props:
            continue
        val = props[f.name]
        if isinstance(getattr(base, f.name), tuple):
            if isinstance(val, str):
                parts = [s for s in val.replace(",", " ").split() if s]
                try:
                    val = tuple(float(s) for s in parts)
                except ValueError:
                    raise ValueError(f"{plugin}: {f.name}: expected numbers separated by commas, "
                                     f"got {props[f.name]!r}") from None
            else:
                val = (float(val),)
        kw[f.name] = val
    try:
        return replace(base, **kw)
    except ValueError as e:
        raise ValueError(f"{plugin}: {e}") from None


def npr_bsdf_base():
    """The ``NPRBSDF`` base class for the current Mitsuba variant (built once per variant)."""
    key = mi.variant()
    if key in _BASES:
        return _BASES[key]

    class NPRBSDF(mi.BSDF):
        """Base class: albedo/roughness textures + a style's parameters; see the module docstring."""

        #: Style name in :data:`npr_mi.shading.formulas.STYLES` (set by subclasses).
        style: str = ""
        #: The plugin's registered name (for error messages).
        plugin_name: str = ""

        def __init__(self, props):
            super().__init__(props)
            name, self._formula, default = resolve_style(self.style)
            self.albedo = props.get_texture("albedo", 0.5)
            self.roughness = props.get_texture("roughness") if "roughness" in props else None
            self.params = self.read_params(props, type(default))
            self._jit = as_jit(self.params)
            self.m_flags = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
            self.m_components = [self.m_flags]

        # --- parameters ----------------------------------------------------
        def read_params(self, props, params_cls):
            """The style's parameters from ``props`` (override for presets etc.)."""
            return params_from_props(params_cls, props, self.plugin_name)

        def _scalar_fields(self):
            return [f.name for f in fields(self.params)
                    if not isinstance(getattr(self.params, f.name), tuple)]

        def traverse(self, cb):
            cb.put("albedo", self.albedo, mi.ParamFlags.Differentiable)
            if self.roughness is not None:
                cb.put("roughness", self.roughness, mi.ParamFlags.Differentiable)
            for name in self._scalar_fields():
                cb.put(name, getattr(self._jit, name), mi.ParamFlags.NonDifferentiable)

        def parameters_changed(self, keys=[]):
            # The traversed values are the very Dr.Jit scalars of ``self._jit``
            # (``mi.SceneParameters`` writes into them in place): validate the
            # new values and keep those objects; restore them on a bad value.
            names = [k for k in keys if k in self._scalar_fields()] if keys else self._scalar_fields()
            kw = {name: float(dr.slice(getattr(self._jit, name), 0)) for name in names}
            try:
                self.params = replace(self.params, **kw)
            except ValueError as e:
                for name in names:
                    dr.scatter(getattr(self._jit, name), float(getattr(self.params, name)), 0)
                raise ValueError(f"{self.plugin_name}: {e}") from None

        # --- the style ---------------------------------------------------------
        def npr_shade(self, si, n, l, v, active=True):
            """The style's colour at ``si`` for unit N, L, V (any common frame)."""
            albedo = self.albedo.eval(si, active)
            rough = None if self.roughness is None else self.roughness.eval_1(si, active)
            return self._formula(n, l, v, albedo, self._jit, rough)

        # --- Mitsuba BSDF interface ----------------------------------------
        def _value(self, si, wo, active):
            cos_i = mi.Frame3f.cos_theta(si.wi)
            cos_o = mi.Frame3f.cos_theta(wo)
            active = active & (cos_i > 0.0) & (cos_o > 0.0)
            rho = self.npr_shade(si, mi.Vector3f(0.0, 0.0, 1.0), wo, si.wi, active)
            return rho, cos_o, active

        def sample(self, ctx, si, sample1, sample2, active=True):
            bs = dr.zeros(mi.BSDFSample3f)
            if not ctx.is_enabled(mi.BSDFFlags.DiffuseReflection):
                return bs, mi.Color3f(0.0)
            wo = mi.warp.square_to_cosine_hemisphere(sample2)
            bs.wo = wo
            bs.pdf = mi.warp.square_to_cosine_hemisphere_pdf(wo)
            bs.eta = 1.0
            bs.sampled_type = mi.UInt32(+mi.BSDFFlags.DiffuseReflection)
            bs.sampled_component = mi.UInt32(0)
            rho, _, ok = self._value(si, wo, active)
            ok = ok & (bs.pdf > 0.0)
            bs.pdf = dr.select(ok, bs.pdf, 0.0)
            return bs, dr.select(ok, rho, 0.0)

        def eval(self, ctx, si, wo, active=True):
            if not ctx.is_enabled(mi.BSDFFlags.DiffuseReflection):
                return mi.Color3f(0.0)
            rho, cos_o, ok = self._value(si, wo, active)
            return dr.select(ok, rho * (cos_o * dr.inv_pi), 0.0)

        def pdf(self, ctx, si, wo, active=True):
            if not ctx.is_enabled(mi.BSDFFlags.DiffuseReflection):
                return mi.Float(0.0)
            ok = active & (mi.Frame3f.cos_theta(si.wi) > 0.0) & (mi.Frame3f.cos_theta(wo) > 0.0)
            return dr.select(ok, mi.warp.square_to_cosine_hemisphere_pdf(wo), 0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

        def eval_diffuse_reflectance(self, si, active=True):
            return self.albedo.eval(si, active)

        def to_string(self):
            p = ", ".join(f"{k}={v}" for k, v in self.params.to_dict().items() if k != "style")
            return f"{type(self).__name__}[albedo={self.albedo}, {p}]"

    _BASES[key] = NPRBSDF
    return NPRBSDF
