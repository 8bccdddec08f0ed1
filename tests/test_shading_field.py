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


def _jit_kernels(fn):
    """The hashes of the JIT kernels ``fn()`` launches (Dr.Jit's kernel history).

    Compared by hash, not by a cache-hit flag, so the answer does not depend on
    what the kernel cache on disk holds: a parameter baked into a kernel as a
    literal changes the kernel's IR and therefore its hash.
    """
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clears the history
        out = fn()
        hashes = [k["hash"] for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert np.all(np.isfinite(out))
    return out, set(hashes)


RUNS = {
    "gooch": [(GOOCH_1998, "point:1,2,3", (1, 1, 1)), (GOOCH_PAPER, "point:-3,1,2", (0, 0, 0))],
    "toon": [(ToonParams(thresholds=(0.0, 0.5), levels=(0.1, 0.5, 1.0), rim=0.2), "dir:0,-1,0", (1, 1, 1)),
             (ToonParams(thresholds=(-0.3, 0.8), levels=(0.2, 0.4, 0.9), rim=0.7, rim_power=2), "dir:1,0,0",
              (0.5, 0.5, 0.5))],
    "blinn_phong": [(BlinnPhongParams(shininess=8), "headlight", (1, 1, 1)),
                    (BlinnPhongParams(shininess=1000, specular=0.1, ambient=0.3), "headlight", (0, 1, 0))],
}


@pytest.mark.parametrize("style", sorted(RUNS))
def test_new_parameter_values_reuse_the_kernel(aovs, style):
    first, second = RUNS[style]
    other = analytic_sphere_aovs(CAM, center=(0.1, 0.0, -0.2), radius=0.9, albedo=(0.2, 0.9, 0.4), roughness=0.5)
    a, warm = _jit_kernels(lambda: shade_aovs(aovs, first[0], first[1], CAM, first[2]))
    b, measured = _jit_kernels(lambda: shade_aovs(other, second[0], second[1], CAM, second[2]))
    assert measured, "no kernel ran"
    assert measured <= warm, f"{style}: new parameter values compiled {len(measured - warm)} new kernel(s)"
    assert np.abs(a - b).max() > 0.1  # the new values were really used


def test_another_image_size_reuses_the_kernel():
    # the warm-up camera is new too (its rays are not cached yet), so both calls run the same steps
    cam1 = Camera(look_at((-0.5, 1.0, 4.0)), 40, 32, np.radians(45))
    cam2 = cam1.with_resolution(24, 20)
    aovs1 = analytic_sphere_aovs(cam1, radius=1.0, roughness=0.25)
    aovs2 = analytic_sphere_aovs(cam2, radius=0.9, roughness=0.5)
    _, warm = _jit_kernels(lambda: shade_aovs(aovs1, GOOCH_PAPER, "point:1,2,3", cam1))
    out, measured = _jit_kernels(lambda: shade_aovs(aovs2, GOOCH_PAPER, "point:1,2,3", cam2))
    assert out.shape == (20, 24, 3)
    assert measured and measured <= warm, "a new image size compiled a new kernel"
