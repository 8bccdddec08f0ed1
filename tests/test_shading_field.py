"""The field path: shade_aovs on AOV maps (analytic sphere AOVs in numpy)."""
import drjit as dr
import numpy as np
import pytest

from npr_mi.data.cameras import Camera, look_at
from npr_mi.shading import (GOOCH_1998, GOOCH_PAPER, BlinnPhongParams, ToonParams, analytic_sphere_aovs,
                            shade_aovs)

CAM = Camera(look_at((0.8, 1.2, 4.3)), 40, 32, np.radians(45))


@pytest.fixture(scope="module")
def aovs():
    return analytic_sphere_aovs(CAM, radius=1.0, albedo=(0.7, 0.5, 0.3), roughness=0.25)


def test_gooch_matches_closed_form_and_background(aovs):
    img = shade_aovs(aovs, GOOCH_PAPER, "dir:1,-1,-0.5", CAM, background=(0.2, 0.3, 0.4))
    assert img.shape == (32, 40, 3) and img.dtype == np.float32
    m = aovs["opacity"] > 0
    assert 50 < m.sum() < m.size - 50
    l = -np.array([1, -1, -0.5]) / np.linalg.norm([1, -1, -0.5])
    t = (1 + aovs["normal"][m] @ l)[:, None] / 2
    kd = aovs["albedo"][m]
    p = GOOCH_PAPER
    ref = t * (np.array([p.y, p.y, 0]) + p.beta * kd) + (1 - t) * (np.array([0, 0, p.b]) + p.alpha * kd)
    np.testing.assert_allclose(img[m], ref, atol=2e-5)
    np.testing.assert_allclose(img[~m], np.broadcast_to([0.2, 0.3, 0.4], img[~m].shape), atol=1e-7)


def test_point_light_uses_depth_and_roughness(aovs):
    o, d = CAM.rays()
    m = aovs["opacity"] > 0
    p = (o + aovs["depth"][..., None] * d)[m]
    lp = np.array([2.0, 3.0, 1.0])
    l = (lp - p) / np.linalg.norm(lp - p, axis=-1, keepdims=True)
    v = -d[m]
    n = aovs["normal"][m]
    h = (l + v) / np.linalg.norm(l + v, axis=-1, keepdims=True)
    bp = BlinnPhongParams(ambient=0.05, specular=0.8, shininess=24.0)
    img = shade_aovs(aovs, bp, "point:2,3,1", CAM)
    spec = 0.8 * np.maximum(np.sum(n * h, -1), 0) ** 24 * (1 - 0.25)
    ref = aovs["albedo"][m] * (0.05 + np.maximum(np.sum(n * l, -1), 0))[:, None] + spec[:, None]
    np.testing.assert_allclose(img[m], ref, atol=5e-5)
    # roughness 1 removes the highlight
    rough = dict(aovs, roughness=np.ones_like(aovs["depth"]))
    img1 = shade_aovs(rough, bp, "point:2,3,1", CAM)
    np.testing.assert_allclose(img1[m], ref - spec[:, None], atol=5e-5)
    assert spec.max() > 0.1  # the highlight was really there


def test_soft_blend_and_premultiplied(aovs):
    soft = dict(aovs, opacity=aovs["opacity"] * 0.25)
    full = shade_aovs(aovs, "toon", None, CAM, background=(0, 0, 0))
    img = shade_aovs(soft, "toon", None, CAM, background=(1, 1, 1))
    m = aovs["opacity"] > 0
    np.testing.assert_allclose(img[m], 0.25 * full[m] + 0.75, atol=1e-6)
    np.testing.assert_allclose(img[~m], 1.0)
    # premultiplied albedo/depth, divided back by opacity
    pre = dict(soft, albedo=soft["albedo"] * soft["opacity"][..., None], depth=soft["depth"] * soft["opacity"])
    a = shade_aovs(pre, "blinn_phong", "point:1,2,3", CAM, premultiplied=True)
    b = shade_aovs(soft, "blinn_phong", "point:1,2,3", CAM)
    np.testing.assert_allclose(a, b, atol=2e-5)


def test_nan_aovs_and_unnormalised_normals_stay_finite(aovs):
    bad = {k: v.copy() for k, v in aovs.items()}
    m = bad["opacity"] == 0
    bad["normal"][m] = np.nan
    bad["depth"][m] = np.inf
    bad["albedo"][m] = np.nan
    bad["normal"][~m] *= 3.0  # a blended, non-unit normal is normalised
    for style in ("blinn_phong", "specular", "gooch", ToonParams(rim=0.5, specular=1.0)):
        img = shade_aovs(bad, style, "point:0,0,3", CAM)
        assert np.all(np.isfinite(img))
        ref = shade_aovs(aovs, style, "point:0,0,3", CAM)
        np.testing.assert_allclose(img, ref, atol=2e-5)


def test_argument_errors(aovs):
    with pytest.raises(ValueError, match="missing 'normal'"):
        shade_aovs({k: v for k, v in aovs.items() if k != "normal"}, "gooch", None, CAM)
    with pytest.raises(ValueError, match="missing 'depth'"):
        shade_aovs({k: v for k, v in aovs.items() if k != "depth"}, "gooch", "point:0,0,1", CAM)
    with pytest.raises(ValueError, match=r"aovs\['opacity'\]: expected shape"):
        shade_aovs(aovs, "gooch", None, CAM.with_resolution(20, 16))
    with pytest.raises(ValueError, match="^light"):
        shade_aovs(aovs, "gooch", "area:1,2,3", CAM)
    with pytest.raises(ValueError, match="^background"):
        shade_aovs(aovs, "gooch", None, CAM, background=(1, 1))
    # specular-only needs no albedo
    no_albedo = {k: v for k, v in aovs.items() if k != "albedo"}
    assert np.all(np.isfinite(shade_aovs(no_albedo, "specular", None, CAM)))


def _compiled(history):
    return sum(1 for k in history if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit", True))


def test_new_parameter_values_reuse_the_kernel(aovs):
    cam2 = CAM.with_resolution(24, 20)
    aovs2 = analytic_sphere_aovs(cam2, radius=0.9, roughness=0.5)
    runs = {
        "gooch": [(GOOCH_1998, "point:1,2,3", (1, 1, 1), CAM, aovs),
                  (GOOCH_PAPER, "point:-3,1,2", (0, 0, 0), cam2, aovs2)],
        "toon": [(ToonParams(thresholds=(0.0, 0.5), levels=(0.1, 0.5, 1.0), rim=0.2), "dir:0,-1,0", (1, 1, 1), CAM, aovs),
                 (ToonParams(thresholds=(-0.3, 0.8), levels=(0.2, 0.4, 0.9), rim=0.7, rim_power=2), "dir:1,0,0",
                  (0.5, 0.5, 0.5), cam2, aovs2)],
        "blinn_phong": [(BlinnPhongParams(shininess=8), "headlight", (1, 1, 1), CAM, aovs),
                        (BlinnPhongParams(shininess=1000, specular=0.1, ambient=0.3), "headlight", (0, 1, 0), cam2, aovs2)],
    }
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for style, (first, second) in runs.items():
            shade_aovs(first[4], first[0], first[1], first[3], first[2])
            dr.kernel_history()  # clears the history
            out = shade_aovs(second[4], second[0], second[1], second[3], second[2])
            hist = dr.kernel_history()
            assert any(k.get("type") == dr.KernelType.JIT for k in hist), "no kernel ran"
            assert _compiled(hist) == 0, (style, hist)
            assert np.all(np.isfinite(out))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
