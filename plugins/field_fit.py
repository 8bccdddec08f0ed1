r"""Fitting integrator: emission–absorption ray marching of a shaded field, differentiated by radiative backpropagation.

Parameters: the ``pluginparameters`` table of the class docstring.

Along a ray :math:`x(t) = o + t\,\omega` inside the box, samples :math:`t_i = t_0 + (i + \xi)\,\delta`
(one jitter ξ per ray) give :math:`\alpha_i = 1 - e^{-\sigma_i \delta}`,
:math:`T_i = \prod_{j<i} (1 - \alpha_j)` and

.. math:: L = \sum_i T_i \alpha_i c_i + T_N L_{bg}, \qquad A = \sum_i T_i \alpha_i ,

with :math:`(\sigma_i, c_i)` from :class:`npr_mi.field.shading_model.ShadingModel`.

Radiative backpropagation (Nimier-David et al. 2020): the primal pass returns
:math:`L` and :math:`A`; the adjoint pass re-marches the same samples carrying the
radiance still to come, :math:`L^{rest}_i = L - \sum_{j<i} T_j\alpha_j c_j`, and at each
sample back-propagates :math:`\delta L \cdot (T_i \alpha_i c_i - \delta\,\sigma_i\,
L^{rest}_{i+1})` (and the same for :math:`A` with :math:`c = 1`, :math:`L_{bg} = 0`):
the second term is the derivative through :math:`e^{-\sigma_i \delta}` of everything
behind the sample, written without dividing by a transmittance that may underflow.
Every sample's gradient is scattered into the parameter grids inside the loop
(``dr.backward_from``), so no AD graph of the loop is kept and no iteration limit
is needed.  Shadow transmittance grids are treated as constants (refreshed by the fit).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from mitsuba.ad.integrators.common import RBIntegrator


class FieldFitIntegrator(RBIntegrator):
    r"""
    .. _integrator-field_fit:

    Field fitting (:monosp:`field_fit`)
    -----------------------------------

    Differentiable renderer of a :class:`~npr_mi.field.shading_model.ShadingModel`
    (radiative backpropagation; see the module docstring for the model).

    .. pluginparameters::

     * - field
       - |string|
       - Optional fit file (``.npz``) to render; in a fit the model is attached
         from Python (``integrator.model = ShadingModel(...)``).

     * - step_scale
       - |float|
       - Marching step in voxels of the σ grid. (Default: 0.75)

     * - transmittance_eps
       - |float|
       - Rays stop once the transmittance T drops below this. (Default: 1e-3)

     * - normal_weight
       - |float|
       - Weight of the normal-consistency term :math:`\sum_i w_i \max(0, n_i\cdot\omega)^2`
         back-propagated with the image gradients. (Default: 0)
    """

    def __init__(self, props=mi.Properties()):
        super().__init__(props)
        self.step_scale = float(props.get("step_scale", 0.75))
        self.transmittance_eps = float(props.get("transmittance_eps", 1e-3))
        self.normal_weight = float(props.get("normal_weight", 0.0))
        if self.step_scale <= 0:
            raise ValueError(f"step_scale: must be > 0, got {self.step_scale}")
        self.model = None
        path = props.get("field", "")
        if path:
            from npr_mi.field.io import load_field
            from npr_mi.field.fit import model_from_field

            self.model = model_from_field(load_field(path))

    def step_size(self) -> float:
        """World-space marching step of the attached model."""
        return float(self.step_scale * min(self.model.voxel_size))

    @dr.syntax
    def march(self, mode, o, d, jitter, δL=None, δA=None, L_total=None, A_total=None,
              δN=None, active=True):
        """March rays ``(o, d)``; primal returns ``(L, A)``, backward propagates ``δL, δA``.

        Parameters
        ----------
        mode : dr.ADMode
            ``Primal`` or ``Backward``.
        o, d : mi.Point3f, mi.Vector3f
            Ray origins and unit directions.
        jitter : mi.Float
            Per-ray offset in [0, 1) of the first sample (the same in both passes).
        δL, δA : mi.Color3f, mi.Float
            Adjoint radiance and opacity (backward only).
        L_total, A_total : mi.Color3f, mi.Float
            Result of the primal pass (backward only).
        δN : mi.Float, optional
            Weight of the normal-consistency term per ray (backward only).
        """
        if self.model is None:
            raise RuntimeError("field_fit: no field attached (set the 'field' property or .model)")
        model = self.model
        primal = mode == dr.ADMode.Primal
        bbox = mi.ScalarBoundingBox3f(model.bbox_min.tolist(), model.bbox_max.tolist())
        hit, t0, t1 = bbox.ray_intersect(mi.Ray3f(o, d))
        t0 = dr.fmax(t0, 0.0)
        active = mi.Bool(active) & hit & (t1 > t0)
        step = self.step_size()
        wo = -d
        bg = mi.Color3f(model.background)
        eps = self.transmittance_eps

        t = t0 + jitter * step
        T = mi.Float(1.0)
        L = mi.Color3f(0.0)
        A = mi.Float(0.0)
        Lrest = mi.Color3f(0.0 if primal else L_total)
        Arest = mi.Float(0.0 if primal else A_total)
        use_normal = (not primal) and δN is not None and model.kind == "shaded"
        active &= t < t1
        while dr.hint(active, label="field_fit"):
            p = o + d * t
            if dr.hint(primal, mode="scalar"):
                sigma, c, _ = model.sample(p, wo, active)
                tr = dr.exp(-sigma * step)
                w = T * (1.0 - tr)
                L += w * c
                A += w
            else:
                with dr.resume_grad():
                    sigma, c, n = model.sample(p, wo, active)
                    tr = dr.exp(-sigma * step)
                    w_ad = T * (1.0 - tr)
                    w = dr.detach(w_ad)
                    Lc = w * dr.detach(c)
                    Lrest_after = Lrest - Lc
                    Arest_after = Arest - w
                    term_L = w_ad * c - (step * sigma) * Lrest_after
                    term_A = w_ad - (step * sigma) * Arest_after
                    obj = dr.dot(δL, term_L) + δA * term_A
                    if dr.hint(use_normal, mode="scalar"):
                        cosb = dr.fmax(dr.dot(n, d), 0.0)
                        obj += δN * w * cosb * cosb
                    dr.backward_from(dr.select(active, obj, 0.0))
                Lrest = Lrest_after
                Arest = Arest_after
                L += Lc
                A += w
            T *= tr
            t += step
            active &= (t < t1) & (T > eps)
        return L + T * bg, A

    def sample(self, mode, scene, sampler, ray, δL=None, state_in=None, active=True, **kwargs):
        """Mitsuba entry point (``mi.render``): RGB over the known background, alpha as validity."""
        jitter = sampler.next_1d(active)
        o, d = mi.Point3f(ray.o), mi.Vector3f(ray.d)
        if mode == dr.ADMode.Primal:
            L, A = self.march(mode, o, d, jitter, active=active)
            return mi.Spectrum(L), mi.Bool(active), [], mi.Spectrum(L)
        if mode == dr.ADMode.Backward:
            L_total = mi.Color3f(state_in)
            self.march(mode, o, d, jitter, δL=mi.Color3f(δL), δA=mi.Float(0.0), L_total=L_total,
                       A_total=mi.Float(0.0), active=active)
            return mi.Spectrum(L_total), mi.Bool(active), [], None
        raise RuntimeError("field_fit: forward-mode derivatives are not supported")

    def to_string(self):
        return (f"FieldFitIntegrator[step_scale={self.step_scale}, "
                f"transmittance_eps={self.transmittance_eps}]")


mi.register_integrator("field_fit", lambda props: FieldFitIntegrator(props))
