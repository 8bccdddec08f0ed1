"""Shared test fixtures' building blocks: a tiny sphere scene and a Chamfer distance to a sphere."""
import numpy as np
import trimesh
from scipy.spatial import cKDTree


#: The lights of :func:`sphere_fit_data`.
SPHERE_LIGHTS = [{"type": "directional", "direction": [-0.4, -1.0, -0.3], "irradiance": [3.0] * 3},
                 {"type": "constant", "radiance": [0.3] * 3}]


def sphere_fit_data(radius: float = 0.6, views: int = 8, res: int = 24):
    """A tiny in-memory FitData: a diffuse sphere under :data:`SPHERE_LIGHTS`, path-traced.

    Returns ``(data, lights)``.
    """
    import mitsuba as mi

    from npr_mi.data import sphere_cameras
    from npr_mi.fit import FitData, field_box

    lights = SPHERE_LIGHTS
    cams = sphere_cameras(views, 4.0, np.radians(40), res, seed=2)
    scene = mi.load_dict({
        "type": "scene",
        "obj": {"type": "sphere", "radius": radius,
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.4, 0.3]}}},
        "sun": {"type": "directional", "direction": lights[0]["direction"],
                "irradiance": {"type": "rgb", "value": [3.0] * 3}},
        "amb": {"type": "constant", "radiance": {"type": "rgb", "value": [0.3] * 3}},
        "integrator": {"type": "path", "max_depth": 2, "hide_emitters": True},
    })
    imgs = []
    for c in cams:
        img = np.array(mi.render(scene, sensor=c.sensor(spp=4)), np.float32)
        a = img[..., 3:4]
        imgs.append(np.concatenate([np.where(a > 1e-4, img[..., :3] / np.maximum(a, 1e-4), 0.0), a], -1))
    lo, hi = field_box(([-radius] * 3, [radius] * 3), margin=1.0)
    return FitData(cams, np.stack(imgs), lights, lo, hi, diffuse_only=True), lights


def sphere_dataset(root, config, radius: float = 0.8):
    """Render the sphere scene of :func:`sphere_scene_xml` into ``root/ds`` (no line maps)."""
    from npr_mi.data import make_dataset

    scene = root / "ball.xml"
    scene.write_text(sphere_scene_xml(radius))
    return make_dataset(scene, root / "ds", config, lines=False)


def sphere_scene_xml(radius: float = 0.8) -> str:
    """A diffuse sphere at the origin under a sun and constant ambient (Mitsuba 3 XML)."""
    return f"""<scene version="3.0.0">
    <integrator type="path"><integer name="max_depth" value="2"/>
        <boolean name="hide_emitters" value="true"/></integrator>
    <shape type="sphere"><float name="radius" value="{radius}"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.45, 0.3"/></bsdf></shape>
    <emitter type="directional"><vector name="direction" value="-0.4, -0.8, -0.45"/>
        <rgb name="irradiance" value="3, 3, 3"/></emitter>
    <emitter type="constant"><rgb name="radiance" value="0.25, 0.25, 0.25"/></emitter>
</scene>
"""


def chamfer_to_sphere(mesh, centre, radius, n=4000, seed=0):
    """Symmetric Chamfer distance between a mesh and an analytic sphere.

    The mesh is sampled 25x more densely than the sphere so that the
    sphere-to-mesh term measures the surface, not the sample spacing.
    """
    pts, _ = trimesh.sample.sample_surface(mesh, 25 * n, seed=seed)
    to_sphere = np.abs(np.linalg.norm(pts - centre, axis=1) - radius).mean()
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(n, 3))
    s = centre + radius * s / np.linalg.norm(s, axis=1, keepdims=True)
    to_mesh = cKDTree(pts).query(s)[0].mean()
    return 0.5 * (to_sphere + to_mesh)


def soft_slab(scale=1.0):
    """A slab below z = 0.25 whose σ ramps up over 4 voxels and whose normal grid turns from +z
    (at the entry) to 70° off it (deep inside): the shell of a fitted surface, exaggerated."""
    from npr_mi.field.grid import Field

    n = 16
    z = -1.0 + (np.arange(n) + 0.5) * 2.0 / n  # voxel centres along z (the grid's first axis)
    sig = np.clip((0.25 - z) / 0.5, 0.0, 1.0) * 15.0 * scale
    theta = np.radians(70.0) * np.clip((0.25 - z) / 1.0, 0.0, 1.0)
    sigma = np.broadcast_to(sig[:, None, None], (n, n, n)).astype(np.float32).copy()
    nrm = np.stack([np.sin(theta), np.zeros(n), np.cos(theta)], -1)
    normal = np.broadcast_to(nrm[:, None, None, :], (n, n, n, 3)).astype(np.float32).copy()
    return Field((-1, -1, -1), (1, 1, 1), sigma, normal=normal), z, sig, nrm


def normal_where_opacity_reaches(q, z, sig, nrm):
    """The slab's normal on the ray x = y = 0 (downwards) where its opacity reaches ``q``:
    σ and the normal grid interpolated linearly between voxel centres, σ integrated finely."""
    zs = np.linspace(0.99, -0.99, 200001)
    s = np.interp(zs, z, sig)
    tau = np.concatenate([[0.0], np.cumsum(0.5 * (s[1:] + s[:-1]) * np.abs(np.diff(zs)))])
    zq = zs[np.argmax(1.0 - np.exp(-tau) >= q)]
    v = np.array([np.interp(zq, z, nrm[:, k]) for k in range(3)])
    return v / np.linalg.norm(v)
