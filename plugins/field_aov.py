r"""AOV integrator of a fitted field: albedo, depth, normal, roughness and opacity by ray marching.

Parameters: the ``pluginparameters`` table of the class docstring.

The film receives R, G, B (the albedo composited over black, :math:`\sum_k w_k\rho_k`,
or black when albedo is not requested), A (1 where the ray met any density) and
then the AOV channels ``albedo.R/G/B``, ``depth.T``, ``normal.X/Y/Z``,
``roughness.T``, ``opacity.T`` in the order asked for
(:func:`npr_mi.field.march.split_channels` turns the developed film into arrays).

Per sample it runs :func:`npr_mi.field.march.march` (the same kernel as
:func:`npr_mi.field.march.render_aovs`) and :func:`npr_mi.field.march.resolve`;
conventions — depth = expected termination distance from the ray origin
normalised by opacity, normals read where the ray's opacity reaches
``normal_opacity`` (the surface's entry) and facing the camera, background = 0 —
are documented in :mod:`npr_mi.field.march`.  With
several samples per pixel the film averages the per-sample AOVs (average
normals are then no longer exactly unit length).  Mitsuba starts camera rays
on the near-clip plane, so depths are short by ``near_clip`` (1e-3 for
:meth:`npr_mi.data.cameras.Camera.sensor_dict`).
"""
from __future__ import annotations

import mitsuba as mi


class FieldAOVIntegrator(mi.SamplingIntegrator):
    r"""
    .. _integrator-field_aov:

    Field AOVs (:monosp:`field_aov`)
    --------------------------------

    Ray-marching AOV integrator of a :class:`~npr_mi.field.grid.Field`.

    .. pluginparameters::

     * - field
       - |string|
       - Field file (``.npz`` from :func:`npr_mi.field.io.save_field`), resolved
         with Mitsuba's file resolver.  May be left out and set from Python with
         :meth:`FieldAOVIntegrator.set_field`.

     * - aovs
       - |string|
       - Comma-separated subset of ``albedo,depth,normal,roughness,opacity``.
         Only these are computed. (Default: all)

     * - step
       - |float|
       - Longest march segment in world units. (Default: half a σ voxel)

     * - normals
       - |string|
       - Normal source: ``auto`` (the normal grid if present, else the cubic
         B-spline σ gradient), ``gradient`` (exact trilinear σ gradient, faster),
         ``cubic`` or ``grid``. (Default: ``auto``)

     * - normal_opacity
       - |float|
       - Opacity along the ray at which its normal is read from the field's normal
         grid, in (0, 1); 0: the opacity-weighted mean of the samples' normals instead
         (σ-gradient normals always take the mean). (Default: 0.15)

     * - skip_empty
       - |bool|
       - Skip unoccupied cells of the field's occupancy grid. (Default: true)

     * - jitter
       - |bool|
       - Random position of the σ sample in each segment. (Default: false, midpoints)

    """

    def __init__(self, props=mi.Properties()):
        super().__init__(props)
        from npr_mi.field.normals import NORMAL_MODES
        from npr_mi.field.march import AOVS, NORMAL_OPACITY, check_normal_opacity, parse_aovs

        self.aovs = parse_aovs(props.get("aovs", ",".join(AOVS)))
        step = props.get("step", None)
        self.step = None if step is None else float(step)
        if self.step is not None and not self.step > 0:
            raise ValueError(f"field_aov: step must be > 0, got {self.step}")
        self.normals = str(props.get("normals", "auto"))
        if self.normals not in NORMAL_MODES:
            raise ValueError(f"field_aov: normals must be one of {', '.join(NORMAL_MODES)}, "
                             f"got {self.normals!r}")
        q = float(props.get("normal_opacity", NORMAL_OPACITY))
        self.normal_opacity = None if q == 0.0 else check_normal_opacity(q)  # 0: the weighted mean
        self.skip_empty = bool(props.get("skip_empty", True))
        self.jitter = bool(props.get("jitter", False))
        self.field = None
        self.field_path = str(props.get("field", ""))
        if self.field_path:
            from npr_mi.field.io import load_field

            fr = mi.file_resolver() if hasattr(mi, "file_resolver") else mi.Thread.thread().file_resolver()
            resolved = fr.resolve(self.field_path)
            self.set_field(load_field(str(resolved)))

    def set_field(self, field) -> None:
        """Render ``field`` (a :class:`~npr_mi.field.grid.Field`)."""
        from npr_mi.field.grid import Field
        from npr_mi.field.march import check_step

        if not isinstance(field, Field):
            raise ValueError(f"field_aov: expected a Field, got {type(field).__name__}")
        check_step(field, self.step)
        self.field = field

    def aov_names(self):
        from npr_mi.field.march import aov_channel_names

        return aov_channel_names(self.aovs)

    def sample(self, scene, sampler, ray, medium=None, active=True):
        from npr_mi.field.march import march, resolve

        if self.field is None:
            raise ValueError("field_aov: no field (set the 'field' parameter or call set_field)")
        offset = sampler.next_1d(active) if self.jitter else 0.5
        d = mi.Vector3f(ray.d)
        raw = march(self.field, mi.Point3f(ray.o), d, self.aovs, step=self.step, tmax=ray.maxt,
                    offset=offset, skip_empty=self.skip_empty, normals=self.normals, active=active,
                    normal_opacity=self.normal_opacity)
        vals = resolve(raw, d, self.aovs)
        rgb = raw["albedo"] if "albedo" in raw else mi.Color3f(0.0)
        out = []
        for a in self.aovs:
            v = vals[a]
            if isinstance(v, mi.Float):
                out.append(v)
            else:
                out.extend([v[0], v[1], v[2]])
        valid = mi.Bool(active) & (raw["weight"] > 0.0)
        return mi.Spectrum(rgb), valid, out

    def to_string(self):
        return (f"FieldAOVIntegrator[field={self.field_path!r}, aovs={','.join(self.aovs)}, "
                f"step={self.step}, normals={self.normals}, normal_opacity={self.normal_opacity}, "
                f"skip_empty={self.skip_empty}]")


mi.register_integrator("field_aov", lambda props: FieldAOVIntegrator(props))
