"""Rendering a Mitsuba scene into dataset views: path-traced RGBA and ground-truth AOVs.

* :func:`load_scene` loads and validates an XML scene (errors name the file).
* :class:`ViewRenderer` path-traces many views of one loaded scene with one
  sensor whose pose is updated through ``mi.traverse``, so every view reuses
  the same compiled kernel.
* :func:`render_gt` casts one primary ray through each pixel centre with
  ``scene.ray_intersect`` and returns the ground-truth AOVs.
* :func:`material_table` describes each shape's material (type, roughness,
  whether it is diffuse).

Roughness convention: the *perceptual* roughness ``r`` in [0, 1] of
Mitsuba's ``principled`` BSDF; microfacet BSDFs given by their GGX/Beckmann
``alpha`` report ``r = sqrt(alpha)``; smooth (specular) BSDFs report 0 and
diffuse ones 1.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .cameras import Camera

DIFFUSE_CLASSES = ("SmoothDiffuse",)
SMOOTH_CLASSES = ("SmoothConductor", "SmoothDielectric", "SmoothPlastic", "ThinDielectric")


def load_scene(path, **params):
    """Load a Mitsuba XML scene that contains at least one shape and one emitter.

    Parameters
    ----------
    path : str or Path
        The XML file.
    **params
        ``$name`` defaults of the XML (``spp=16`` ...).

    Returns
    -------
    mi.Scene

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    ValueError
        Mitsuba rejects the file, the scene has no shape, no emitter, or shapes
        without extent.  The message names the file.
    """
    import mitsuba as mi

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such scene file")
    try:
        scene = mi.load_file(str(path), **{k: str(v) for k, v in params.items()})
    except Exception as e:  # Mitsuba raises RuntimeError with a multi-line message
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        reason = lines[-1] if lines else type(e).__name__
        raise ValueError(f"{path}: Mitsuba cannot load this scene: {reason}") from None
    if len(scene.shapes()) == 0:
        raise ValueError(f"{path}: the scene has no shape (mesh) to render")
    if len(scene.emitters()) == 0:
        raise ValueError(f"{path}: the scene has no emitter (light): every view would be black")
    bb = scene.bbox()
    lo, hi = np.array(bb.min, dtype=np.float64), np.array(bb.max, dtype=np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.max(hi - lo) > 0):
        raise ValueError(f"{path}: the scene's shapes have no extent "
                         f"(bounding box {lo.tolist()} .. {hi.tolist()})")
    return scene


# ---------------------------------------------------------------- materials ---
def _first_value(params, suffixes):
    for key in params.keys():
        for s in suffixes:
            if key == s or key.endswith("." + s):
                v = np.asarray(params[key], dtype=np.float64)
                return float(v.mean()) if v.size else None
    return None


def bsdf_info(bsdf) -> dict:
    """Type, roughness and diffuseness of one BSDF (see the module's roughness convention)."""
    import mitsuba as mi

    cls = bsdf.class_name()
    params = mi.traverse(bsdf)
    inner = cls
    if cls.startswith("TwoSided"):
        # the front-side BSDF of a two-sided wrapper decides
        # the class name only ("Principled BSDF :\n  base_color: ..." -> "Principled")
        inner = (str(bsdf).split("brdf[0] = ")[-1].split("[")[0].split()[:1] or [cls])[0]
    diffuse = inner in DIFFUSE_CLASSES or (cls.startswith("TwoSided") and "Diffuse" in inner)
    if diffuse:
        rough = 1.0
    else:
        r = _first_value(params, ("roughness.value", "roughness.data", "roughness"))
        if r is not None:
            rough = r
        else:
            a = _first_value(params, ("alpha.value", "alpha.data", "alpha", "alpha_u.value", "alpha_u"))
            if a is not None:
                rough = float(np.sqrt(max(a, 0.0)))
            elif inner in SMOOTH_CLASSES:
                rough = 0.0
            else:
                rough = 1.0
    return {"bsdf": cls if inner == cls else f"{cls}({inner})", "roughness": float(np.clip(rough, 0, 1)),
            "diffuse": bool(diffuse)}


def material_table(scene) -> list[dict]:
    """One dict per shape: ``shape`` (id), ``index`` (Mitsuba registry index), ``bsdf``,
    ``roughness`` and ``diffuse``."""
    import drjit as dr
    import mitsuba as mi

    out = []
    for sh in scene.shapes():
        idx = int(np.asarray(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(sh)))[0])
        info = bsdf_info(sh.bsdf())
        out.append({"shape": sh.id(), "index": idx, **info})
    return out


# ---------------------------------------------------------------- RGBA ---
def premultiplied_to_straight(rgba: np.ndarray) -> np.ndarray:
    """Divide colour by alpha where alpha > 0 (film output is alpha-premultiplied)."""
    rgba = np.asarray(rgba, dtype=np.float32).copy()
    a = rgba[..., 3:4]
    with np.errstate(divide="ignore", invalid="ignore"):
        rgb = np.where(a > 1e-6, rgba[..., :3] / np.maximum(a, 1e-6), 0.0)
    rgba[..., :3] = rgb
    rgba[..., 3] = np.clip(rgba[..., 3], 0.0, 1.0)
    return rgba


def sampler_spp(spp: int, sampler: str) -> int:
    """The sample count a Mitsuba ``sampler`` takes for a request of ``spp``.

    ``stratified`` needs a square count: ``spp`` goes to the nearest square
    (128 -> 121, 12 -> 9, 13 -> 16; never 0).  ``ldsampler`` needs a power of
    four and is rounded up.  The others take ``spp`` as is.
    """
    spp = int(spp)
    if spp < 1:
        raise ValueError(f"spp: must be >= 1, got {spp}")
    if sampler == "stratified":
        r = max(1, int(np.floor(np.sqrt(spp))))
        if (r + 1) ** 2 - spp < spp - r * r:
            r += 1
        return r * r
    if sampler == "ldsampler":
        return int(4 ** int(np.ceil(np.log(spp) / np.log(4) - 1e-9)))
    return spp


class ViewRenderer:
    """Path-trace views of one loaded scene, reusing one sensor and one compiled kernel.

    Parameters
    ----------
    scene : mi.Scene
        A loaded scene.
    spp : int
        Samples per pixel.
    max_depth : int
        Path length of Mitsuba's ``path`` integrator (2 = direct light only,
        3 = one indirect bounce).
    rfilter : str
        Film reconstruction filter (``box``: each pixel integrates its own
        footprint, matching ground truth through pixel centres best).
    sampler : str
        Mitsuba sampler.  ``stratified`` (default) jitters the samples of each
        pixel in a sqrt(spp) x sqrt(spp) grid of strata.  Measured on spot at
        256² against a 1024-spp reference: 45.6 dB foreground PSNR (144 spp,
        1.9 s/view) against 31.1 dB for ``independent`` at 128 spp (1.2 s/view).
        It needs a square sample count, so ``spp`` goes to the nearest square
        (128 -> 121); :attr:`spp_used` says what was taken.

    Notes
    -----
    Emitters are hidden from camera rays (``hide_emitters``), so the film's
    alpha is the object's pixel coverage and the background is transparent.
    """

    def __init__(self, scene, spp: int = 128, max_depth: int = 3, rfilter: str = "box",
                 sampler: str = "stratified"):
        import mitsuba as mi

        if int(spp) < 1:
            raise ValueError(f"spp: must be >= 1, got {spp}")
        if int(max_depth) < 1:
            raise ValueError(f"max_depth: must be >= 1, got {max_depth}")
        self.scene = scene
        self.spp = int(spp)
        self.max_depth = int(max_depth)
        self.rfilter = rfilter
        self.sampler = sampler
        self.spp_used = sampler_spp(self.spp, sampler)
        self.integrator = mi.load_dict({"type": "path", "max_depth": self.max_depth, "hide_emitters": True})
        self._sensor = None
        self._params = None
        self._key = None

    def _sensor_for(self, camera: Camera):
        import mitsuba as mi

        key = (camera.width, camera.height, round(camera.fov_x, 12))
        if key != self._key:
            self._sensor = camera.sensor(spp=self.spp_used, rfilter=self.rfilter, sampler=self.sampler)
            self._params = mi.traverse(self._sensor)
            self._key = key
        else:
            self._params["to_world"] = mi.AffineTransform4f(camera.mitsuba_to_world().matrix)
            self._params.update()
        return self._sensor

    def render(self, camera: Camera, seed: int = 0) -> np.ndarray:
        """(H, W, 4) float32: linear RGB with *straight* alpha in the last channel.

        Raises
        ------
        KeyboardInterrupt
            When Ctrl-C arrived during the render: Mitsuba's own handler takes the signal
            then and ends the render early, so the image would be incomplete and Python would
            never see the interrupt.
        """
        import mitsuba as mi

        sensor = self._sensor_for(camera)
        img = mi.render(self.scene, sensor=sensor, integrator=self.integrator, seed=int(seed), spp=self.spp_used)
        img = np.asarray(img, dtype=np.float32)
        if self.integrator.should_stop():  # wound down by an interrupt (reset when a render starts)
            raise KeyboardInterrupt
        return premultiplied_to_straight(img)


# ---------------------------------------------------------------- ground truth ---
def render_gt(scene, camera: Camera, materials: list[dict] | None = None) -> dict[str, np.ndarray]:
    """Ground-truth AOVs through the pixel centres of ``camera``.

    Parameters
    ----------
    scene : mi.Scene
    camera : Camera
    materials : list of dict, optional
        :func:`material_table` of ``scene`` (computed when omitted).

    Returns
    -------
    dict
        ``albedo`` (H, W, 3) diffuse reflectance (``bsdf.eval_diffuse_reflectance``),
        ``depth`` (H, W) distance along the ray, ``normal`` (H, W, 3) unit
        world-space shading normal turned towards the camera, ``roughness``
        (H, W) (module convention), ``mask`` (H, W) 1 on the object.  All
        float32; background pixels are 0 in every layer.
    """
    import drjit as dr
    import mitsuba as mi

    if materials is None:
        materials = material_table(scene)
    h, w = camera.height, camera.width
    o, d = camera.rays()
    o = o.reshape(-1, 3).astype(np.float32)
    d = d.reshape(-1, 3).astype(np.float32)
    from npr_mi.jit import upload

    ray = mi.Ray3f(upload(o, mi.Point3f), upload(d, mi.Vector3f))
    si = scene.ray_intersect(ray)
    valid = si.is_valid()
    bsdf = si.bsdf(ray)
    albedo = dr.select(valid, bsdf.eval_diffuse_reflectance(si, valid), 0.0)
    n = si.sh_frame.n
    n = dr.select(dr.dot(n, ray.d) > 0, -n, n)
    n = dr.select(valid, n, 0.0)
    depth = dr.select(valid, si.t, 0.0)
    sid = dr.select(valid, dr.reinterpret_array(mi.UInt32, si.shape), 0)
    dr.eval(albedo, n, depth, sid, valid)

    mask = np.asarray(valid, dtype=np.float32)
    sid = np.asarray(sid)
    lut = np.zeros(max([m["index"] for m in materials] + [0]) + 1, dtype=np.float32)
    for m in materials:
        lut[m["index"]] = m["roughness"]
    rough = np.where(mask > 0, lut[np.clip(sid, 0, len(lut) - 1)], 0.0).astype(np.float32)
    alb = np.stack([np.asarray(albedo[i]) for i in range(3)], -1).astype(np.float32)
    nrm = np.stack([np.asarray(n[i]) for i in range(3)], -1).astype(np.float32)
    nn = np.linalg.norm(nrm, axis=-1, keepdims=True)
    nrm = np.where(nn > 0, nrm / np.maximum(nn, 1e-12), 0.0).astype(np.float32)
    return {
        "albedo": alb.reshape(h, w, 3),
        "depth": np.asarray(depth, dtype=np.float32).reshape(h, w),
        "normal": nrm.reshape(h, w, 3),
        "roughness": rough.reshape(h, w),
        "mask": mask.reshape(h, w),
    }
