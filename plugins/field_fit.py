r"""Fitting integrator: emission–absorption ray marching of a shaded field, differentiated by radiative backpropagation.

Parameters: the ``pluginparameters`` table of the class docstring.

Along a ray :math:`x(t) = o + t\,\omega` inside the box, the quadrature of
:mod:`npr_mi.field.quadrature` (the one the AOV march uses): equal segments
:math:`\delta \le` ``step`` tiling the chord, samples :math:`t_i = t_0 + (i + \xi)\,\delta`
(one jitter ξ per ray), :math:`\alpha_i = 1 - e^{-\sigma_i \delta}`,
:math:`T_i = \prod_{j<i} (1 - \alpha_j)` and

.. math:: L = \sum_i T_i \alpha_i c_i + T_N L_{bg}, \qquad A = \sum_i T_i \alpha_i ,

with :math:`(\sigma_i, c_i)` from :class:`npr_mi.field.shading_model.ShadingModel` (the
field's own σ query and its shading state).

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

Occupied range (:meth:`FieldFitIntegrator.set_support`): given a boolean grid over the box
of the cells where a sample can have σ > 0 (the cells whose trilinear stencil touches a
texel that may hold density), each ray first finds, with one lookup per lattice sample,
the first and last lattice samples ``[k_lo, k_hi)`` that fall into such a cell, and both
passes march only those.  The skipped samples have σ = 0, weight 0 and transmittance 1,
so the result is the one of the full lattice, bit for bit, and so are the gradients of
every texel the support grid marks.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from mitsuba.ad.integrators.common import RBIntegrator

from npr_mi.field.grid import ray_box
from npr_mi.field.quadrature import T_MIN, absorb, sample_distance, sample_offset, segments
from npr_mi.fit.losses import normal_consistency
from npr_mi.jit import upload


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
       - Longest marching segment in voxels of the σ grid. (Default: 0.75)

     * - transmittance_eps
       - |float|
       - Rays stop once the transmittance T drops below this. (Default: 1e-3, the AOV march's)

     * - normal_weight
       - |float|
       - Weight of the normal-consistency term :math:`\sum_i w_i \max(0, n_i\cdot\omega)^2`
         back-propagated with the image gradients. (Default: 0)
    """

    def __init__(self, props=mi.Properties()):
        super().__init__(props)
        self.step_scale = float(props.get("step_scale", 0.75))
        self.transmittance_eps = float(props.get("transmittance_eps", T_MIN))
        self.normal_weight = float(props.get("normal_weight", 0.0))
        if self.step_scale <= 0:
            raise ValueError(f"step_scale: must be > 0, got {self.step_scale}")
        self.model = None
        self.support = None
        path = props.get("field", "")
        if path:
            from npr_mi.field.io import load_field
            from npr_mi.field.shading_model import ShadingModel

            self.model = ShadingModel.from_field(load_field(path))

    def step_size(self) -> float:
        """Longest world-space marching segment of the attached model."""
        return float(self.step_scale * min(self.model.voxel_size))

    def set_support(self, mask) -> None:
        """Restrict both passes to the lattice samples that fall into ``mask``'s cells.

        Parameters
        ----------
        mask : (Z, Y, X) bool array or None
            Cells (tiling the model's box) outside of which σ is zero at every point,
            e.g. :func:`npr_mi.field.occupancy.sample_support` of the texels that may
            hold density; ``None`` marches the whole chord.
        """
        if mask is None:
            self.support = None
            return
        m = np.asarray(mask)
        if m.ndim != 3 or m.dtype != bool or 0 in m.shape:
            raise ValueError(f"mask: expected a non-empty (Z, Y, X) bool grid, got {m.dtype} {m.shape}")
        self.support = (upload(m, mi.Bool, bool), tuple(int(s) for s in m.shape))

    def _lattice(self, o, d, jitter):
        model = self.model
        t0, t1, hit = ray_box(model.bbox_min, model.bbox_max, o, d)
        n, delta = segments(t0, t1, hit, dr.opaque(mi.Float, self.step_size()))
        return t0, hit, n, delta, sample_offset(jitter)

    def sample_range(self, o, d, jitter, active=True):
        """First and one-past-last lattice sample ``(k_lo, k_hi)`` of each ray inside the support.

        Without a support grid: ``(0, n)``, the whole chord.  Rays with no sample in the
        support get ``k_lo >= k_hi`` (nothing to march).
        """
        t0, hit, n, delta, off = self._lattice(o, d, jitter)
        if self.support is None:
            return mi.Float(0.0), dr.select(mi.Bool(active) & hit, n, 0.0)
        return self._support_range(o, d, t0, hit, n, delta, off, active)

    @dr.syntax
    def _support_range(self, o, d, t0, hit, n, delta, off, active):
        grid, shape = self.support
        lo = mi.ScalarPoint3f(self.model.bbox_min.tolist())
        sc = np.array(shape[::-1], np.float64) / (self.model.bbox_max - self.model.bbox_min)
        # the support's shape and scale as opaque values: one kernel for every stage's grid
        scale = mi.Vector3f(*(dr.opaque(mi.Float, float(v)) for v in sc))
        Z, Y, X = (dr.opaque(mi.UInt32, int(v)) for v in shape)
        zmax, ymax, xmax = (dr.opaque(mi.Float, float(v - 1)) for v in shape)
        k = mi.Float(0.0)
        first = mi.Float(n)
        last = mi.Float(-1.0)
        act = mi.Bool(active) & hit & (n > 0)
        while act:
            c = (dr.fma(d, sample_distance(t0, k, off, delta), o) - lo) * scale
            ix = mi.UInt32(dr.clip(dr.floor(c.x), 0.0, xmax))
            iy = mi.UInt32(dr.clip(dr.floor(c.y), 0.0, ymax))
            iz = mi.UInt32(dr.clip(dr.floor(c.z), 0.0, zmax))
            occ = dr.gather(mi.Bool, grid, (iz * Y + iy) * X + ix, act)
            first = dr.select(occ & (k < first), k, first)
            last = dr.select(occ, k, last)
            k += 1.0
            act &= k < n
        return first, last + 1.0

    @dr.syntax
    def march(self, mode, o, d, jitter, δL=None, δA=None, L_total=None, A_total=None,
              δN=None, active=True, k_range=None, return_end: bool = False):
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
        k_range : (mi.Float, mi.Float), optional
            :meth:`sample_range` of the rays (computed here when not given).
        return_end : bool
            Primal only: also return ``k_end``, one past the last sample each ray evaluated
            (``k_lo`` where it evaluated none).  ``(k_lo, k_end)`` as the backward pass's
            ``k_range`` marches exactly the primal's samples.
        """
        if self.model is None:
            raise RuntimeError("field_fit: no field attached (set the 'field' property or .model)")
        model = self.model
        primal = mode == dr.ADMode.Primal
        t0, hit, n, delta, off = self._lattice(o, d, jitter)
        k_lo, k_hi = k_range if k_range is not None else self.sample_range(o, d, jitter, active)
        k_hi = dr.minimum(k_hi, n)
        active = mi.Bool(active) & hit & (k_lo < k_hi)
        wo = -d
        bg = mi.Color3f(model.background)
        eps = self.transmittance_eps

        k = mi.Float(k_lo)
        T = mi.Float(1.0)
        L = mi.Color3f(0.0)
        A = mi.Float(0.0)
        Lrest = mi.Color3f(0.0 if primal else L_total)
        Arest = mi.Float(0.0 if primal else A_total)
        use_normal = (not primal) and δN is not None
        # past the ray's entry into the surface (opacity q_in), the normal read there (the crossing
        # sample's) shades it, as npr_mi.field.march reads the normal AOV
        q_in = float(model.normal_opacity) if model.use_normal_grid else 0.0
        entry = q_in > 0.0
        n_in = mi.Vector3f(0.0)
        entered = mi.Bool(False)
        while dr.hint(active, label="field_fit"):
            n_given = n_in if entry else None  # None: every sample reads its own normal
            p = dr.fma(d, sample_distance(t0, k, off, delta), o)
            if dr.hint(primal, mode="scalar"):
                sigma, c, nrm = model.sample(p, wo, active, normal=n_given, given=entered)
                w, tr = absorb(T, sigma, delta)
                L += w * c
            else:
                with dr.resume_grad():
                    sigma, c, nrm = model.sample(p, wo, active, normal=n_given, given=entered)
                    w_ad, tr = absorb(T, sigma, delta)
                    w = dr.detach(w_ad)
                    Lc = w * dr.detach(c)
                    Lrest_after = Lrest - Lc
                    Arest_after = Arest - w
                    term_L = w_ad * c - (delta * sigma) * Lrest_after
                    term_A = w_ad - (delta * sigma) * Arest_after
                    obj = dr.dot(δL, term_L) + δA * term_A
                    if dr.hint(use_normal, mode="scalar"):
                        obj += δN * normal_consistency(w, nrm, d)
                    dr.backward_from(dr.select(active, obj, 0.0))
                Lrest = Lrest_after
                Arest = Arest_after
                L += Lc
                tr = dr.detach(tr)
                nrm = dr.detach(nrm)
            if dr.hint(entry, mode="scalar"):
                cross = active & ~entered & (A + w >= q_in)  # the same sample in both passes
                n_in = dr.select(cross, nrm, n_in)
                entered |= cross
            A += w
            T *= tr
            k += 1.0
            active &= (k < k_hi) & (T > eps)
        out = (L + T * bg, A)
        return out + (k,) if return_end else out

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
