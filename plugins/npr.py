"""The ``npr`` integrator plugin: NPR styles evaluated exactly, on meshes or on a fitted field.

Parameters: the ``pluginparameters`` table of the class docstring.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from npr_mi.jit import upload
from npr_mi.shading.formulas import BlinnPhongParams, GoochParams, as_jit, blinn_phong
from npr_mi.shading.lights import HEADLIGHT, light_from_props, light_from_scene


def _shade_instance(bsdf, si, n, l, v, fallback, active):
    """Per-BSDF body of the dispatch: the NPR style, or Lambert for other BSDFs."""
    if hasattr(bsdf, "npr_shade"):
        return bsdf.npr_shade(si, n, l, v, active)
    albedo = bsdf.eval_diffuse_reflectance(si, active)
    return blinn_phong(n, l, v, albedo, fallback)


def camera_from_sensor(sensor):
    """The :class:`npr_mi.data.cameras.Camera` of a Mitsuba perspective sensor."""
    from npr_mi.data.cameras import Camera

    params = mi.traverse(sensor)
    m = np.array(params["to_world"].matrix, dtype=np.float64).reshape(4, 4)
    c2w = m @ np.diag([-1.0, 1.0, -1.0, 1.0])
    w, h = (int(x) for x in sensor.film().size())
    fov_x = float(np.asarray(params["x_fov"]).reshape(-1)[0])
    return Camera(c2w, w, h, np.radians(fov_x))


class NPRIntegrator(mi.SamplingIntegrator):
    r"""
    .. _integrator-npr:

    Non-photorealistic shading (:monosp:`npr`)
    ------------------------------------------

    .. pluginparameters::

     * - light
       - |string|
       - The light: ``point:x,y,z``, ``dir:x,y,z`` (the direction the light
         travels) or ``headlight`` (a light at the eye). (Default: the scene's
         first ``point``, ``spot`` or ``directional`` emitter, else ``headlight``)

     * - light_position
       - |point|
       - Alternatively, the position of a point light.

     * - light_direction
       - |vector|
       - Alternatively, the travel direction of a directional light.

     * - background
       - |spectrum|
       - Linear RGB returned for rays that miss every shape (the film's alpha
         channel, if any, still marks them as empty). (Default: 1.0, white)

     * - field
       - |string|
       - A fitted field file (``fit.npz``). When given, the integrator renders
         the field instead of the scene's shapes: its AOVs (albedo, depth,
         normal, roughness, opacity) are shaded with the nested BSDF's style
         and blended over ``background`` by opacity, with the sensor's sample
         count as rays per pixel. (Default: none)

     * - (nested bsdf)
       - |bsdf|
       - The style for ``field`` (one of ``blinn_phong``, ``specular_only``,
         ``gooch``, ``toon``). (Default: ``gooch``)

    For every camera ray the integrator finds the first surface, turns its
    shading normal :math:`N` towards the viewer, and returns the value of the
    surface's NPR BSDF (``npr_shade``) for the light direction :math:`L` and
    view direction :math:`V` — no cosine foreshortening, fall-off, shadows or
    Monte Carlo estimate, so a pixel equals the style's formula (averaged over
    the pixel's samples). Surfaces with other BSDFs are shaded as Lambertian
    with ambient 0.1 using their diffuse reflectance; emission of area lights
    is not added. The film's alpha marks covered pixels (the field's opacity
    in field mode).

    .. tabs::

        .. code-tab:: xml

            <integrator type="npr">
                <string name="light" value="point:2, 3, 4"/>
            </integrator>

        .. code-tab:: python

            'type': 'npr',
            'light': 'dir:0, -1, 0'
    """

    def __init__(self, props):
        super().__init__(props)
        self.light = light_from_props(props)
        bg = props.get("background", 1.0)
        bg = np.broadcast_to(np.asarray(bg, dtype=np.float64).reshape(-1), (3,))
        if not np.all(np.isfinite(bg)):
            raise ValueError(f"npr: background: expected finite values, got {bg.tolist()}")
        self.background = tuple(float(x) for x in bg)
        self.field_path = props.get("field", "")
        if self.field_path:
            self.field_path = str(mi.file_resolver().resolve(self.field_path))
        self.bsdf = None
        for _, obj in props.objects():
            if isinstance(obj, mi.BSDF):
                if self.bsdf is not None:
                    raise ValueError("npr: give at most one nested bsdf (the style of the field)")
                if not hasattr(obj, "npr_shade"):
                    raise ValueError(f"npr: nested bsdf: {obj.class_name()} is not an NPR style "
                                     "(blinn_phong, specular_only, gooch or toon)")
                self.bsdf = obj
        self._field = None
        if self.field_path:
            from npr_mi.field.io import load_field

            self._field = load_field(self.field_path)  # errors name the file at load time
        self._fallback = BlinnPhongParams(ambient=0.1, specular=0.0)

    # --- lights ----------------------------------------------------------------
    def scene_light(self, scene):
        """The light used for ``scene``: the integrator's own, else the scene's first usable emitter."""
        if self.light is not None:
            return self.light
        return light_from_scene(scene, default=HEADLIGHT)

    # --- the mesh path -----------------------------------------------------------
    def sample(self, scene, sampler, ray, medium=None, active=True):
        light = self.scene_light(scene)
        si = scene.ray_intersect(ray, active)
        hit = mi.Bool(active) & si.is_valid()
        v = -mi.Vector3f(ray.d)
        n = mi.Vector3f(si.sh_frame.n)
        n = dr.select(dr.dot(n, v) < 0.0, -n, n)
        l = light.to_light(si.p, v)
        bsdf = dr.select(hit, si.bsdf(), dr.zeros(mi.BSDFPtr))
        color = dr.dispatch(bsdf, _shade_instance, si, n, l, v,
                            as_jit(self._fallback), hit)
        bg = mi.Color3f(*(dr.opaque(mi.Float, x) for x in self.background))
        result = dr.select(hit, mi.Color3f(color), bg)
        return mi.Spectrum(result), hit, []

    def aov_names(self):
        return []

    # --- the field path ----------------------------------------------------------
    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        if not self.field_path:
            return mi.SamplingIntegrator.render(self, scene, sensor, seed, spp, develop, evaluate)
        if isinstance(sensor, int):
            sensor = scene.sensors()[sensor]
        from npr_mi.field.march import render_aovs
        from npr_mi.shading.field import needed_aovs, shade_aovs

        camera = camera_from_sensor(sensor)
        style = self.bsdf.params if self.bsdf is not None else GoochParams()
        light = self.scene_light(scene)
        names = needed_aovs(style.style, light, has_roughness=self._field.roughness is not None)
        spp = int(spp) if spp else int(sensor.sampler().sample_count())
        aovs = render_aovs(self._field, camera, aovs=names, spp=spp, seed=int(seed))
        rgb = shade_aovs(aovs, style, light, camera, self.background)
        channels = sensor.film().prepare([]) - 1  # minus the weight channel
        if channels >= 4:
            alpha = np.asarray(aovs["opacity"], np.float32)[..., None]
            rgb = np.concatenate([rgb, alpha] + [np.ones_like(alpha)] * (channels - 4), axis=-1)
        return upload(rgb, mi.TensorXf)

    def to_string(self):
        light = self.light.spec() if self.light is not None else "scene"
        return (f"NPRIntegrator[light={light}, background={self.background}, "
                f"field={self.field_path!r}, bsdf={self.bsdf}]")


mi.register_integrator("npr", lambda props: NPRIntegrator(props))
