"""The field path: NPR styles applied to rendered AOV maps.

A fitted field is rendered once into AOVs (``npr_mi.field`` does that:
``{'albedo': (H, W, 3), 'depth': (H, W), 'normal': (H, W, 3),
'roughness': (H, W), 'opacity': (H, W)}``); :func:`shade_aovs` shades them
with the same formula functions the BSDF plugins call and blends the result
over a background by opacity.  Shading never re-marches the field.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from npr_mi.jit import upload

from .formulas import as_jit, safe_normalize, style_of
from .lights import parse_light


#: Styles that show one AOV as it is (no shading).
RAW_STYLES = ("albedo", "depth", "normal", "roughness")


def needed_aovs(style, light, has_roughness: bool = True) -> tuple:
    """The AOVs a style needs (a raw style: itself and opacity; ``rgb``: none).

    ``style`` is a raw style name, ``'rgb'``, or a shading style (its name or
    its parameter object, :func:`npr_mi.shading.formulas.style_of`).
    """
    if isinstance(style, str) and style in RAW_STYLES:
        return (style, "opacity")
    if isinstance(style, str) and style == "rgb":
        return ()
    names = ["normal", "opacity"]
    if style_of(style).style != "specular":
        names.append("albedo")
    if parse_light(light).kind == "point":
        names.append("depth")
    if has_roughness:
        names.append("roughness")
    return tuple(names)

#: Opacities below this count as empty when un-premultiplying AOVs.
OPACITY_EPS = 1e-6


def _float(a: np.ndarray) -> mi.Float:
    """``mi.Float`` of ``a`` flattened (:func:`npr_mi.jit.upload`: one kernel from call to call); NaN/inf read as 0."""
    x = upload(a, mi.Float)
    return dr.select(dr.isfinite(x), x, 0.0)  # NaN/inf AOV values read as 0


def _vec3(a: np.ndarray, cls=None):
    """A 3-vector Dr.Jit array (default ``mi.Vector3f``) of ``a`` (..., 3); NaN/inf components read as 0."""
    cls = mi.Vector3f if cls is None else cls  # looked up at call time (variant-agnostic)
    a = np.asarray(a, dtype=np.float32).reshape(-1, 3)
    return cls(_float(a[:, 0]), _float(a[:, 1]), _float(a[:, 2]))


def _map(aovs: dict, key: str, shape: tuple, required: bool = True):
    if key not in aovs or aovs[key] is None:
        if required:
            raise ValueError(f"aovs: missing {key!r} (have {', '.join(sorted(aovs))})")
        return None
    a = np.asarray(aovs[key], dtype=np.float32)
    if a.shape == shape[:2] + (1,) and len(shape) == 2:
        a = a[..., 0]
    if a.shape != shape:
        raise ValueError(f"aovs[{key!r}]: expected shape {shape}, got {a.shape}")
    return a


def _ray_directions(camera):
    """Unit ray directions through the pixel centres as Dr.Jit arrays.

    The rays of :func:`npr_mi.field.march.camera_rays` (the convention of
    ``Camera.pixel_directions``, computed on the device from opaque camera
    parameters: a new view costs no host work and compiles nothing).
    """
    from npr_mi.field.march import camera_rays

    return camera_rays(camera)[1]


def shade_aovs(aovs: dict, style, light, camera, background=(1.0, 1.0, 1.0),
               premultiplied: bool = False) -> np.ndarray:
    """Shade AOV maps with an NPR style and blend over ``background`` by opacity.

    Parameters
    ----------
    aovs : dict of numpy arrays
        ``normal`` (H, W, 3) and ``opacity`` (H, W) always; ``albedo``
        (H, W, 3) for every style but ``specular``; ``depth`` (H, W, the
        distance along the ray) for a point light; ``roughness`` (H, W) when
        present scales the specular terms by (1 − roughness).
    style : parameter dataclass or str
        The style's parameter object (:class:`~npr_mi.shading.formulas.GoochParams`,
        …), or a style name for its defaults (``'blinn_phong'``,
        ``'specular'``, ``'gooch'``, ``'toon'``; see
        :func:`npr_mi.shading.formulas.style_of`).
    light : Light, str or None
        The light (``'point:x,y,z'``, ``'dir:x,y,z'``, ``'headlight'``);
        ``None`` is the headlight.
    camera : npr_mi.data.cameras.Camera
        The camera the AOVs were rendered from (its size must match).
    background : (3,) float
        Linear RGB behind the object.
    premultiplied : bool
        True when ``albedo`` and ``depth`` are opacity-weighted sums (they are
        divided by the opacity before shading); normals are normalised anyway.

    Returns
    -------
    (H, W, 3) float32 array
        Linear RGB, ``opacity·style + (1 − opacity)·background`` (a soft blend).

    Notes
    -----
    Parameter values, the light's vector, the camera origin and the
    background enter the kernel as opaque Dr.Jit scalars and the AOVs are
    copied to 64-byte aligned buffers, so shading again with other values,
    another view or another image size reuses the compiled kernel.  The ray
    directions are computed on the device in the same kernel, and the result is read
    back one channel at a time (no size-specific export kernel).  NaN/inf AOV
    values read as 0.
    """
    params = style_of(style)
    name, fn = params.style, params.formula
    light = parse_light(light)
    h, w = camera.height, camera.width
    bg = np.asarray(background, dtype=np.float64).reshape(-1)
    if bg.shape != (3,) or not np.all(np.isfinite(bg)):
        raise ValueError(f"background: expected three finite numbers, got {background!r}")

    opacity = _map(aovs, "opacity", (h, w))
    normal = _map(aovs, "normal", (h, w, 3))
    albedo = _map(aovs, "albedo", (h, w, 3), required=name != "specular")
    roughness = _map(aovs, "roughness", (h, w), required=False)
    depth = _map(aovs, "depth", (h, w), required=light.kind == "point")

    a = dr.clip(_float(opacity), 0.0, 1.0)
    # the camera's rays through the pixel centres (the convention of Camera.pixel_directions)
    rd = _ray_directions(camera)
    v = -rd
    n = safe_normalize(_vec3(normal), v)
    kd = mi.Color3f(0.0) if albedo is None else _vec3(albedo, mi.Color3f)
    t = None if depth is None else _float(depth)
    if premultiplied:
        inv = dr.select(a > OPACITY_EPS, dr.rcp(dr.fmax(a, OPACITY_EPS)), 0.0)
        kd = kd * inv
        t = None if t is None else t * inv
    if light.kind == "point":
        origin = mi.Point3f(*(dr.opaque(mi.Float, float(x)) for x in camera.origin))
        p = origin + rd * t
    else:
        p = mi.Point3f(0.0)
    l = light.to_light(p, v)
    r = None if roughness is None else _float(roughness)
    c = fn(n, l, v, kd, as_jit(params), r)
    bgj = mi.Color3f(*(dr.opaque(mi.Float, float(x)) for x in bg))
    out = a * c + (1.0 - a) * bgj
    dr.eval(out)
    # one flat channel at a time: exporting the nested Color3f as a whole would run a
    # scatter kernel with the image size baked in (a new kernel for every new size)
    rgb = np.stack([np.asarray(out[i], dtype=np.float32) for i in range(3)], axis=-1)
    return np.ascontiguousarray(rgb.reshape(h, w, 3))


def analytic_sphere_aovs(camera, center=(0.0, 0.0, 0.0), radius: float = 1.0,
                         albedo=(0.8, 0.8, 0.8), roughness: float | None = None) -> dict:
    """Exact AOVs of a sphere seen by ``camera`` through its pixel centres (numpy).

    A reference for the field path: pixels whose centre ray hits the sphere
    get opacity 1, the albedo, the distance along the ray, the outward unit
    normal and the roughness (when given); the others opacity 0 and zeros.
    """
    c = np.asarray(center, dtype=np.float64)
    o, d = camera.rays()
    oc = o - c
    b = np.sum(oc * d, axis=-1)
    disc = b * b - (np.sum(oc * oc, axis=-1) - radius * radius)
    hit = disc >= 0
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    hit &= t > 0
    t = np.where(hit, t, 0.0)
    p = o + t[..., None] * d
    nrm = np.where(hit[..., None], (p - c) / radius, 0.0)
    out = {
        "albedo": np.where(hit[..., None], np.asarray(albedo, np.float64), 0.0).astype(np.float32),
        "depth": t.astype(np.float32),
        "normal": nrm.astype(np.float32),
        "opacity": hit.astype(np.float32),
    }
    if roughness is not None:
        out["roughness"] = np.where(hit, float(roughness), 0.0).astype(np.float32)
    return out
