"""Scale and offset invariance: a scene scaled by s and moved gives the same fit, scan and mesh.

Densities scale as 1/s (:mod:`npr_mi.field.units`); opacities, images, normals and silhouettes
do not change.  The scaled scenes are built exactly (scaled camera positions, the same
directional and constant lights, or a point light moved with the scene), so the reference for
every comparison is the canonical run.
"""
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data import Camera, sphere_cameras
from npr_mi.field.export import auto_level
from npr_mi.field.grid import Field
from npr_mi.field.occupancy import build_occupancy
from npr_mi.field.shading_model import render_rgb
from npr_mi.field.units import REFERENCE_SIDE, density_scale, world_density
from npr_mi.field.voxelize import field_from_sdf
from npr_mi.fit import FitData, fit_field
from npr_mi.fit.config import preset
from npr_mi.fit.hull import scale_density_params, world_config
from npr_mi.fit.params import initial_params

#: (scale, offset) of the moved copies of the canonical scene.
PLACEMENTS = {"canonical": (1.0, (0.0, 0.0, 0.0)), "half": (0.5, (0.3, -0.2, 0.25)),
              "large": (1.5, (-0.4, 0.1, 0.2))}  # "large": only in the cheaper tests
LIGHTS = [{"type": "directional", "direction": [-0.4, -1.0, -0.3], "irradiance": [3.0] * 3},
          {"type": "constant", "radiance": [0.3] * 3}]
FOV = np.radians(40)


def _moved(cam: Camera, s: float, c) -> Camera:
    m = np.array(cam.c2w, np.float64)
    m[:3, 3] = np.asarray(c) + s * m[:3, 3]
    return Camera(m, cam.width, cam.height, cam.fov_x)


#: The point light of the point-lit copies (canonical placement): position and intensity.
LAMP = ((1.2, 2.0, 1.4), 20.0)


def _scene(s: float, c, point: bool = False):
    """Two spheres of different albedo, scaled by ``s`` about the origin and moved to ``c``; lit
    by ``LIGHTS``, or with ``point`` by the lamp ``LAMP`` (moved with them, intensity × s², so
    the object receives the same light) and the same ambient."""
    c = np.asarray(c, np.float64)
    sph = lambda centre, r, rgb: {  # noqa: E731
        "type": "sphere", "center": (c + s * np.asarray(centre)).tolist(), "radius": s * r,
        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": rgb}}}
    key = ({"type": "point", "position": (c + s * np.asarray(LAMP[0])).tolist(),
            "intensity": {"type": "rgb", "value": [LAMP[1] * s * s] * 3}} if point else
           {"type": "directional", "direction": LIGHTS[0]["direction"],
            "irradiance": {"type": "rgb", "value": LIGHTS[0]["irradiance"]}})
    return mi.load_dict({
        "type": "scene", "a": sph((-0.15, 0.0, 0.0), 0.6, [0.7, 0.4, 0.2]),
        "b": sph((0.45, 0.35, 0.2), 0.3, [0.2, 0.5, 0.7]), "key": key,
        "amb": {"type": "constant", "radiance": {"type": "rgb", "value": LIGHTS[1]["radiance"]}},
        "integrator": {"type": "path", "max_depth": 2, "hide_emitters": True},
    })


def _render(scene, cams, spp=8):
    out = []
    for cam in cams:
        img = np.array(mi.render(scene, sensor=cam.sensor(spp=spp), seed=0), np.float32)
        a = img[..., 3:4]
        rgb = np.where(a > 1e-4, img[..., :3] / np.maximum(a, 1e-4), 0.0)
        out.append(np.concatenate([rgb, a], -1))
    return np.stack(out)


def _data(name: str, n_views=10, res=40, point: bool = False):
    """The scene of placement ``name`` seen from moved cameras; with ``point`` lit by the lamp
    and with the lights hidden (``lights`` empty)."""
    s, c = PLACEMENTS[name]
    cams = [_moved(k, s, c) for k in sphere_cameras(n_views, 4.0, FOV, res, seed=3)]
    lo = np.asarray(c) + s * np.full(3, -1.0)
    hi = np.asarray(c) + s * np.full(3, 1.0)
    return FitData(cams, _render(_scene(s, c, point), cams), [] if point else LIGHTS, lo, hi, diffuse_only=True)


@pytest.fixture(scope="module")
def fits():
    cfg = preset("fast", resolutions=(16, 32), iterations=(30, 30), batch_rays=2048, light_grid_res=32,
                 shadow_refresh=20)
    out = {}
    for name in ("canonical", "half"):
        data = _data(name)
        res = fit_field(data, cfg, seed=0)
        s, c = PLACEMENTS[name]
        held = _moved(Camera(sphere_cameras(1, 4.0, FOV, 40, seed=11)[0].c2w, 40, 40, FOV), s, c)
        rgb, alpha = render_rgb(res.model, held)
        gt = _render(_scene(s, c), [held], spp=4)[0]
        gt[..., :3] = gt[..., :3] * gt[..., 3:] + (1.0 - gt[..., 3:])  # over the white background
        out[name] = dict(res=res, data=data, rgb=rgb, alpha=alpha, gt=gt)
    return out


def _psnr(a, b):
    return float(-10 * np.log10(max(np.mean((a - b) ** 2), 1e-12)))


def _iou(a, b):
    return float(np.sum((a > 0.5) & (b > 0.5)) / max(np.sum((a > 0.5) | (b > 0.5)), 1))


def test_moved_scene_fits_to_the_same_images_and_opacities(fits):
    # Before densities were stated relative to the box (σ init, its learning rate, its TV
    # weight and Adam's ε on world-unit gradients), the half-size copy differed by 0.6 dB on
    # the held-out view, 0.3 in opacity at the outline, 28 % of σ_max in the grids.
    ref = fits["canonical"]
    ref_psnr = _psnr(ref["rgb"], ref["gt"][..., :3])
    ref_iou = _iou(ref["alpha"], ref["gt"][..., 3])
    assert ref_psnr > 22.0 and ref_iou > 0.9  # the canonical fit itself works
    f = fits["half"]
    s = PLACEMENTS["half"][0]
    # held-out view: the same accuracy against the truth ...
    assert abs(_psnr(f["rgb"], f["gt"][..., :3]) - ref_psnr) < 0.05
    assert abs(_iou(f["alpha"], f["gt"][..., 3]) - ref_iou) < 0.002
    # ... because it renders the same image (not merely an equally good one)
    assert _psnr(f["rgb"], ref["rgb"]) > 45.0
    assert np.abs(f["alpha"] - ref["alpha"]).max() < 0.02
    for a, b in zip(f["res"].stats, ref["res"].stats):  # training PSNR of every stage
        assert abs(a["psnr"] - b["psnr"]) < 0.05
    # the grids: σ scaled by 1/s (the same optical depth per voxel), the same normals
    sig, sig_ref = f["res"].field.sigma, ref["res"].field.sigma
    assert np.percentile(np.abs(sig * s - sig_ref), 99) < 0.01 * sig_ref.max()
    assert np.percentile(np.abs(f["res"].field.normal - ref["res"].field.normal), 99) < 0.02
    assert f["res"].field.meta["density_scale"] == pytest.approx(
        density_scale(f["data"].bbox_min, f["data"].bbox_max))
    assert f["res"].field.meta["fit_config"] == ref["res"].field.meta["fit_config"]  # reference units


def test_density_units_transform_as_densities():
    lo, hi = np.full(3, -1.06), np.full(3, 1.06)
    assert density_scale(lo, hi) == 1.0 and REFERENCE_SIDE == 2.12
    for s, c in ((0.5, (0.3, -0.2, 0.25)), (1.5, (0.0, 0.0, 0.0)), (0.01, (100.0, 5.0, -3.0))):
        k = density_scale(np.asarray(c) + s * lo, np.asarray(c) + s * hi)
        assert k == pytest.approx(1.0 / s, rel=1e-9)
        assert world_density(40.0, np.asarray(c) + s * lo, np.asarray(c) + s * hi) == pytest.approx(40.0 / s)
    # non-cubic box: the largest side decides
    assert density_scale((0, 0, 0), (4.24, 1.0, 0.5)) == pytest.approx(0.5)
    for bad in (((0, 0, 0), (1, 0, 1)), ((0, 0, 0), (np.nan, 1, 1))):
        with pytest.raises(ValueError, match="bbox"):
            density_scale(*bad)
    cfg = preset("default")
    w = world_config(cfg, np.full(3, -0.53), np.full(3, 0.53))  # half-size box: k = 2
    assert (w.sigma_init, w.lr_sigma, w.normal_sigma_sat) == pytest.approx(
        (2 * cfg.sigma_init, 2 * cfg.lr_sigma, 2 * cfg.normal_sigma_sat))
    assert w.weights.tv_sigma == pytest.approx(cfg.weights.tv_sigma / 4)
    assert (w.lr_albedo, w.weights.tv_albedo, w.step_scale) == (cfg.lr_albedo, cfg.weights.tv_albedo,
                                                                cfg.step_scale)
    assert scale_density_params(cfg, 1.0) is cfg
    with pytest.raises(ValueError, match="k"):
        scale_density_params(cfg, 0.0)


def test_initial_density_has_the_same_optical_depth_per_voxel():
    from npr_mi.data.bbox import fit_bbox

    cfg = preset("fast", resolutions=(12, 24), iterations=(1, 1))
    taus, boxes = [], []
    for name in ("canonical", "half", "large"):
        d = _data(name, n_views=6, res=24)
        p = initial_params(d, cfg, specular=False, unknown_lights=False)
        vox = float(np.max(d.bbox_max - d.bbox_min)) / 12
        taus.append(p["sigma"][..., 0] * vox)
        # the box the fit finds from the masks moves and scales with the scene
        s, c = PLACEMENTS[name]
        lo, hi = fit_bbox(d.cameras, d.images[..., 3], resolution=48, report=False)
        boxes.append(np.stack([(lo - np.asarray(c)) / s, (hi - np.asarray(c)) / s]))
    assert taus[0].max() > 1.0  # the hull starts opaque
    assert np.all(boxes[0][0] < -0.7) and np.all(boxes[0][1] > 0.7)  # it holds both spheres
    for t, b in zip(taus[1:], boxes[1:]):
        np.testing.assert_allclose(t, taus[0], rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(b, boxes[0], atol=1e-4)


def _sdf(x):
    a = np.linalg.norm(x - np.array([0.2, 0.15, 0.3]), axis=-1) - 0.35
    b = np.linalg.norm(x - np.array([-0.2, -0.1, -0.3]), axis=-1) - 0.5
    return np.minimum(a, b)


def _scaled_field(s, c, res=32):
    """The same voxelised field in a box scaled by ``s`` and moved to ``c`` (σ / s)."""
    f = field_from_sdf(_sdf, res=res, sigma_max=60.0)
    return Field(np.asarray(c) + s * f.bbox_min, np.asarray(c) + s * f.bbox_max, f.sigma / s, albedo=f.albedo)


def test_scan_defaults_occupancy_and_mesh_level_follow_the_box():
    from npr_mi.edges.scan import SIGMA_MIN_REF, scan

    ref = None
    for s, c in ((1.0, (0, 0, 0)), (0.5, (0.3, -0.2, 0.25)), (1.5, (-1.0, 2.0, 0.5))):
        f = _scaled_field(s, c)
        cam = _moved(Camera(_look(), 48, 48, FOV), s, c)
        sil = {m: scan(f, cam, mode=m) for m in ("sigma", "opacity")}
        k = density_scale(f.bbox_min, f.bbox_max)
        assert sil["sigma"].config["sigma_min"] == pytest.approx(SIGMA_MIN_REF * k)
        occ = build_occupancy(f.sigma, factor=4, diagonal=f.diagonal)
        lvl = auto_level(f.sigma, f.voxel_size, fitted=True) * s
        if ref is None:
            ref = (sil, occ, lvl)
            assert sil["sigma"].silhouette.sum() > 40 and 0.05 < occ.mean() < 0.95
            continue
        for m in ("sigma", "opacity"):
            assert (sil[m].silhouette ^ ref[0][m].silhouette).sum() <= 2, (s, m)
            both = sil[m].silhouette & ref[0][m].silhouette
            np.testing.assert_allclose(sil[m].depth[both] / s, ref[0][m].depth[both], rtol=1e-3)
        np.testing.assert_array_equal(occ, ref[1])
        assert lvl == pytest.approx(ref[2], rel=1e-5)
    # the default threshold needs the box: no size is assumed
    with pytest.raises(ValueError, match="diagonal"):
        build_occupancy(f.sigma)


def _look():
    from npr_mi.data.cameras import look_at

    return look_at((0.5, 0.4, 4.3))


def test_moved_point_lit_scene_fits_the_same_near_sun():
    # the fitted sun's nearness u = R / d is relative to the box: a moved, scaled copy of a
    # point-lit scene finds the same u, direction and irradiance at the box's centre
    cfg = preset("fast", resolutions=(16, 32), iterations=(30, 30), batch_rays=2048, light_grid_res=32,
                 shadow_refresh=20)
    got = {}
    for name in ("canonical", "half"):
        m = fit_field(_data(name, point=True), cfg, seed=0).field.meta
        got[name] = {k: np.asarray(m[k], np.float64) for k in ("sun_near", "sun_dir", "sun_E")}
        got[name]["light"] = m["sun_light"]
    ref, f = got["canonical"], got["half"]
    assert ref["sun_near"][0] > 0.1 and ref["light"]["type"] == "point"  # it did come near
    assert abs(f["sun_near"][0] - ref["sun_near"][0]) < 0.015  # 0.545 against 0.541 here (true 0.64)
    assert f["sun_dir"] @ ref["sun_dir"] > np.cos(np.radians(0.5))
    np.testing.assert_allclose(f["sun_E"], ref["sun_E"], rtol=0.02)
    s, c = PLACEMENTS["half"]
    # the saved point light moves and scales with the scene (intensity × s²)
    np.testing.assert_allclose(f["light"]["position"], np.asarray(c) + s * np.asarray(ref["light"]["position"]),
                               atol=0.02 * s * np.linalg.norm(ref["light"]["position"]))
    np.testing.assert_allclose(f["light"]["intensity"], s * s * np.asarray(ref["light"]["intensity"]), rtol=0.05)
