"""AOV rendering of fields: accuracy on an analytic sphere, empty-space skipping, skipped work,
conventions, and the ``field_aov`` plugin (XML and ``mi.render``)."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data.cameras import Camera, look_at
from npr_mi.field.io import save_field
from npr_mi.field.march import (AOVS, aov_channel_names, parse_aovs, render_aovs,
                                 split_channels)
from npr_mi.field.voxelize import field_from_sdf, sphere_sdf

from helpers import normal_where_opacity_reaches, soft_slab

R = 0.6
CAM = Camera(look_at((0.3, 2.0, 4.0)), 48, 48, np.radians(45))


@pytest.fixture(scope="module")
def sphere():
    f = field_from_sdf(sphere_sdf(radius=R), res=32, sigma_max=1000.0, profile="ramp",
                       albedo=lambda p: np.clip(0.5 + 0.4 * p, 0, 1), roughness=0.25)
    f.update_occupancy()
    return f


@pytest.fixture(scope="module")
def analytic():
    o, d = CAM.rays()
    b = np.sum(o * d, -1)
    impact = np.sqrt(np.maximum(np.sum(o * o, -1) - b * b, 0))  # distance of the ray to the centre
    t = -b - np.sqrt(np.maximum(R * R - impact ** 2, 0))
    n = (o + d * t[..., None]) / R
    return {"o": o, "d": d, "impact": impact, "t": t, "n": n}


@pytest.fixture(scope="module")
def full(sphere):
    return render_aovs(sphere, CAM)


def _angles(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1, 1)))


def test_shapes_and_dtypes(full):
    assert set(full) == set(AOVS)
    assert full["albedo"].shape == (48, 48, 3) and full["normal"].shape == (48, 48, 3)
    for k in ("depth", "opacity", "roughness"):
        assert full[k].shape == (48, 48)
    assert all(v.dtype == np.float32 for v in full.values())


def test_depth_matches_ray_sphere_distance(full, analytic):
    inner = analytic["impact"] < 0.9 * R
    rel = np.abs(full["depth"][inner] - analytic["t"][inner]) / analytic["t"][inner]
    assert np.median(rel) < 0.006
    assert np.percentile(rel, 95) < 0.01


def test_normals_match_sphere(full, analytic):
    inner = analytic["impact"] < 0.9 * R
    ang = _angles(full["normal"][inner], analytic["n"][inner])
    assert ang.mean() < 4.0 and np.percentile(ang, 95) < 8.0
    # unit length and facing the camera
    fg = full["opacity"] > 1e-6
    assert np.allclose(np.linalg.norm(full["normal"][fg], axis=-1), 1, atol=1e-4)
    assert np.all(np.sum(full["normal"][fg] * analytic["d"][fg], -1) <= 1e-6)


def test_trilinear_gradient_normals_are_coarser_but_right(sphere, analytic):
    out = render_aovs(sphere, CAM, aovs="normal", normals="gradient")
    inner = analytic["impact"] < 0.9 * R
    ang = _angles(out["normal"][inner], analytic["n"][inner])
    assert ang.mean() < 16.0 and np.median(ang) < 16.0


def test_opacity_and_silhouette(full, analytic):
    v = 2.0 / 32  # voxel size
    imp, op = analytic["impact"], full["opacity"]
    assert op[imp < R - v].min() > 0.998
    assert op[imp > R + 1.5 * v].max() < 1e-6
    # the 0.5-opacity silhouette lies within a voxel of the true radius
    assert np.all(op[imp < R - 0.5 * v] > 0.5)
    assert np.all(op[imp > R + v] < 0.5)


def test_background_values(full, analytic):
    bg = analytic["impact"] > R + 0.2
    for k in AOVS:
        assert np.all(full[k][bg] == 0), k


def test_albedo_and_roughness_are_unpremultiplied(full, analytic):
    inner = analytic["impact"] < 0.9 * R
    p = analytic["o"] + analytic["d"] * analytic["t"][..., None]
    ref = np.clip(0.5 + 0.4 * p, 0, 1)
    assert np.abs(full["albedo"][inner] - ref[inner]).mean() < 0.03
    edge = (full["opacity"] > 0.05) & (full["opacity"] < 0.95)
    assert edge.any()
    assert np.allclose(full["roughness"][full["opacity"] > 1e-6], 0.25, atol=1e-4)


def test_subsets_match_full_render(sphere, full):
    for aovs in (("depth",), ("opacity",), ("normal", "opacity"), ("albedo",), ("roughness", "depth")):
        out = render_aovs(sphere, CAM, aovs=aovs)
        assert set(out) == set(aovs)
        for k in aovs:
            assert np.allclose(out[k], full[k], atol=1e-5), (aovs, k)


def test_depth_only_does_no_other_lookups(sphere):
    """Traced lookups per kernel: depth alone reads σ (8 texels) and nothing else."""
    for aovs, expect in [("depth", {"sigma"}), ("opacity", {"sigma"}),
                         ("normal", {"sigma", "sigma_cubic"}), ("albedo", {"sigma", "albedo"}),
                         ("roughness", {"sigma", "roughness"}),
                         (AOVS, {"sigma", "sigma_cubic", "albedo", "roughness"})]:
        sphere.lookups.clear()
        render_aovs(sphere, CAM.with_resolution(8), aovs=aovs)
        assert set(sphere.lookups) == expect, aovs
        assert sphere.lookups["sigma"] == 1  # one σ read per step, shared with the gradient


def test_empty_space_skipping_gives_same_aovs(sphere, full):
    assert 0.05 < sphere.occupancy.mean() < 0.7
    ref = render_aovs(sphere, CAM, skip_empty=False)
    for k in AOVS:
        assert np.allclose(ref[k], full[k], atol=1e-5), k


def test_step_independence_of_depth(sphere, analytic):
    """The in-segment termination model keeps depth unbiased as the step grows."""
    inner = analytic["impact"] < 0.9 * R
    d_fine = render_aovs(sphere, CAM, aovs="depth", step=0.01)["depth"][inner]
    d_coarse = render_aovs(sphere, CAM, aovs="depth", step=0.06)["depth"][inner]
    assert abs(np.mean(d_coarse - d_fine)) < 0.01


def test_depth_is_expected_termination_normalised_by_opacity():
    """A semi-transparent slab: depth = E[t | absorbed] (not the T = 1/2 crossing), any opacity."""
    from npr_mi.field.grid import Field

    sigma = np.full((8, 8, 8), 0.3, np.float32)
    f = Field((-1, -1, -1), (1, 1, 1), sigma)
    cam = Camera(look_at((0, 0, 4.0)), 3, 3, np.radians(5))
    out = render_aovs(f, cam, aovs="depth,opacity", step=0.05)
    s, L = 0.3, 2.0
    mean_in = (1 / s - np.exp(-s * L) * (L + 1 / s)) / (1 - np.exp(-s * L))
    assert out["opacity"][1, 1] == pytest.approx(1 - np.exp(-s * L), abs=1e-5)
    assert out["depth"][1, 1] == pytest.approx(3.0 + mean_in, abs=2e-3)


def test_spp_and_jitter(sphere, full, analytic):
    out = render_aovs(sphere, CAM, aovs="opacity,depth,normal", spp=4, seed=1)
    inner = analytic["impact"] < 0.85 * R
    diff = out["depth"][inner] - full["depth"][inner]
    assert np.abs(diff).max() < 0.06 and abs(diff.mean()) < 0.01
    fg = out["opacity"] > 1e-6
    assert np.allclose(np.linalg.norm(out["normal"][fg], axis=-1), 1, atol=1e-4)
    # anti-aliased silhouette: partial opacities appear at the rim
    assert ((out["opacity"] > 0.1) & (out["opacity"] < 0.9)).sum() > 10
    again = render_aovs(sphere, CAM, aovs="opacity", spp=4, seed=1)
    assert np.array_equal(again["opacity"], out["opacity"])


def test_argument_validation(sphere):
    with pytest.raises(ValueError, match="aovs"):
        render_aovs(sphere, CAM, aovs="depth,colour")
    with pytest.raises(ValueError, match="aovs"):
        render_aovs(sphere, CAM, aovs="")
    with pytest.raises(ValueError, match="step"):
        render_aovs(sphere, CAM, step=-1)
    with pytest.raises(ValueError, match="step"):
        render_aovs(sphere, CAM, step=1e-9)
    with pytest.raises(ValueError, match="spp"):
        render_aovs(sphere, CAM, spp=0)
    with pytest.raises(ValueError, match="normals"):
        render_aovs(sphere, CAM, normals="smooth")
    with pytest.raises(ValueError, match="normals"):
        render_aovs(sphere, CAM, normals="grid")  # the sphere has no normal grid
    with pytest.raises(ValueError, match="camera"):
        render_aovs(sphere, "cam")
    assert parse_aovs("depth, normal,depth") == ("depth", "normal")
    assert aov_channel_names("normal,opacity") == ["normal.X", "normal.Y", "normal.Z", "opacity.T"]


def test_normal_grid_is_used_when_present(sphere):
    f = sphere.copy()
    f.normal = np.broadcast_to(np.array([0.0, 0.0, 2.0], np.float32), f.sigma.shape + (3,)).copy()
    cam = Camera(look_at((0, 0, 4.0)), 8, 8, np.radians(30))
    out = render_aovs(f, cam, aovs="normal,opacity")
    fg = out["opacity"] > 0.5
    assert fg.any()
    assert np.allclose(out["normal"][fg], [0, 0, 1], atol=1e-5)
    # traced twice: for the samples before the surface's entry and at the entry point
    assert f.lookups["normal"] == 2 and f.lookups["sigma_cubic"] == 0


def test_normal_is_read_where_the_opacity_reaches_q():
    """The normal AOV is the normal grid's at the ray's entry into the surface (opacity q), not the
    weighted mean over the shell, which mixes in the normals of its inside."""
    f, z, sig, nrm = soft_slab()
    cam = Camera(look_at((0.0, 0.0, 4.0)), 5, 5, np.radians(2.0))
    wants = {}
    for q in (0.15, 0.6):
        got = render_aovs(f, cam, aovs="normal,opacity", step=0.01, normal_opacity=q)
        assert got["opacity"][2, 2] > 0.99
        wants[q] = want = normal_where_opacity_reaches(q, z, sig, nrm)
        assert _angles(got["normal"][2, 2], want) < 1.0
        # the default half-voxel step finds the same point
        default = render_aovs(f, cam, aovs="normal", normal_opacity=q)["normal"][2, 2]
        assert _angles(default, want) < 2.0
    assert _angles(wants[0.15], wants[0.6]) > 5.0  # the two levels are different points of the shell
    mean = render_aovs(f, cam, aovs="normal", step=0.01, normal_opacity=None)["normal"][2, 2]
    assert _angles(mean, wants[0.15]) > 6.0  # the weighted mean leans toward the inside's normals


def test_rays_that_stay_below_q_take_the_weighted_mean():
    f, *_ = soft_slab(scale=0.005)  # a faint fog: opacity about 0.06 along the ray
    cam = Camera(look_at((0.0, 0.0, 4.0)), 5, 5, np.radians(2.0))
    got = render_aovs(f, cam, aovs="normal,opacity", normal_opacity=0.15)
    assert 0.0 < got["opacity"][2, 2] < 0.15
    mean = render_aovs(f, cam, aovs="normal", normal_opacity=None)["normal"][2, 2]
    assert np.allclose(got["normal"][2, 2], mean, atol=1e-5)
    assert _angles(mean, np.array([0.0, 0.0, 1.0])) > 5.0  # the fog's mean is no entry normal
    for bad in (0.0, 1.0, -0.1, "x"):
        with pytest.raises(ValueError, match="normal_opacity"):
            render_aovs(f, cam, aovs="normal", normal_opacity=bad)


def test_plugin_matches_render_aovs(tmp_path, sphere):
    path = save_field(sphere, tmp_path / "fit.npz")
    cam = Camera(look_at((0.3, 2.0, 4.0)), 32, 32, np.radians(45))
    xml = f"""<scene version="3.0.0">
      <integrator type="field_aov">
        <string name="field" value="{path}"/>
        <string name="aovs" value="albedo,depth,normal,roughness,opacity"/>
      </integrator>
    </scene>"""
    scene_xml = mi.load_string(xml)
    integ = scene_xml.integrator()
    assert integ.aov_names() == aov_channel_names(AOVS)
    sensor = cam.sensor(spp=1, sampler="independent")
    img = mi.render(scene_xml, sensor=sensor, spp=1).numpy()
    assert img.shape == (32, 32, 4 + 9)
    got = split_channels(img, AOVS)
    ref = render_aovs(sphere, cam)
    assert np.all(np.isfinite(img))
    # Mitsuba jitters the pixel position: compare where the image is smooth
    o, d = cam.rays()
    b = np.sum(o * d, -1)
    inner = np.sqrt(np.maximum(np.sum(o * o, -1) - b * b, 0)) < 0.8 * R
    err = np.abs(got["depth"][inner] - ref["depth"][inner])
    assert err.mean() < 0.025 and err.max() < 0.12
    assert np.abs(got["opacity"] - ref["opacity"]).mean() < 0.02
    assert _angles(got["normal"][inner], ref["normal"][inner]).mean() < 8.0  # sub-pixel jitter
    assert np.allclose(got["roughness"][inner], 0.25, atol=1e-4)
    # RGB = albedo composited over black, A = coverage
    assert np.abs(img[..., :3][inner] - got["albedo"][inner]).max() < 1e-3


def test_plugin_normal_opacity(tmp_path):
    """``normal_opacity`` of the plugin: the level of render_aovs, 0 for the weighted mean."""
    f, z, sig, nrm = soft_slab()
    path = save_field(f, tmp_path / "slab.npz")
    cam = Camera(look_at((0.0, 0.0, 4.0)), 5, 5, np.radians(2.0))
    for q, ref_q in ((0.6, 0.6), (0.0, None)):
        integ = mi.load_dict({"type": "field_aov", "field": str(path), "aovs": "normal", "step": 0.01,
                              "normal_opacity": q})
        scene = mi.load_dict({"type": "scene", "integrator": integ, "sensor": cam.sensor_dict()})
        got = split_channels(mi.render(scene, spp=4).numpy(), "normal")["normal"][2, 2]
        ref = render_aovs(f, cam, aovs="normal", step=0.01, normal_opacity=ref_q)["normal"][2, 2]
        assert _angles(got / np.linalg.norm(got), ref) < 1.0
    with pytest.raises(Exception, match="normal_opacity"):
        mi.load_dict({"type": "field_aov", "field": str(path), "normal_opacity": 1.5})


def test_plugin_depth_only_and_errors(tmp_path, sphere):
    path = save_field(sphere, tmp_path / "fit.npz")
    cam = Camera(look_at((0.0, 0.0, 4.0)), 16, 16, np.radians(45))
    integ = mi.load_dict({"type": "field_aov", "field": str(path), "aovs": "depth", "step": 0.02})
    assert integ.aov_names() == ["depth.T"]
    scene = mi.load_dict({"type": "scene", "integrator": integ, "sensor": cam.sensor_dict()})
    img = mi.render(scene).numpy()
    assert img.shape[-1] == 5
    assert img[8, 8, 4] == pytest.approx(4.0 - R, abs=0.04)
    with pytest.raises(Exception, match="aovs"):
        mi.load_dict({"type": "field_aov", "field": str(path), "aovs": "shadow"})
    with pytest.raises(Exception, match="missing.npz"):
        mi.load_dict({"type": "field_aov", "field": str(tmp_path / "missing.npz")})


def test_new_step_or_camera_reuses_the_kernel(sphere):
    """Step and rays enter as opaque data: no recompilation when they change."""
    cam = CAM.with_resolution(16)
    render_aovs(sphere, cam, aovs="depth", step=0.05)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clear
        hashes = []
        for step, c in ((0.03, cam), (0.071, cam),
                        (0.03, Camera(look_at((1.5, -2.0, 3.0)), 16, 16, np.radians(50)))):
            render_aovs(sphere, c, aovs="depth", step=step)
            hashes += [k["hash"] for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert len(hashes) == 3 and len(set(hashes)) == 1


def test_camera_rays_follow_the_camera_convention():
    from npr_mi.field.march import camera_rays

    cam = Camera(look_at((1.0, -2.0, 3.0), (0.1, 0.2, 0.0)), 20, 12, np.radians(60))
    o, d, off = camera_rays(cam)
    o_ref, d_ref = cam.rays()
    got_d = np.stack([c.numpy() for c in d], -1).reshape(12, 20, 3)
    got_o = np.stack([c.numpy() for c in o], -1).reshape(12, 20, 3)
    assert np.allclose(got_d, d_ref, atol=1e-6) and np.allclose(got_o, o_ref, atol=1e-6)
    assert off == 0.5
    o4, d4, off4 = camera_rays(cam, spp=4, seed=3, jitter=True)
    d4 = np.stack([c.numpy() for c in d4], -1).reshape(12, 20, 4, 3)
    # sub-pixel samples stay within their pixel's footprint around its centre ray
    ang = np.degrees(np.arccos(np.clip(np.sum(d4 * d_ref[:, :, None], -1), -1, 1)))
    assert ang.max() < np.degrees(cam.fov_x) / 20 and ang.max() > 0
    offs = off4.numpy()
    assert offs.min() >= 0 and offs.max() < 1 and offs.std() > 0.2
