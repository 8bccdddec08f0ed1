"""The specular lobe's reflection of the ambient and the environment (``env_specular``)."""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.field.grid import Field
from npr_mi.field.sh import constant_radiance_coeffs, sh_basis, sh_count, sh_irradiance, sh_radiance
from npr_mi.field.shading_model import ENV_ALBEDO_SIZE, ShadingModel, ggx_env_albedo_table, ggx_specular
from npr_mi.fit.config import preset

R = 8
ROUGH = 0.4
L_A = 0.25


def _brute_albedo(mu: float, rough: float, f0: float, n: int = 600) -> float:
    """``∫ f_s(n, l, ω_o) (n·l) dl`` of :func:`ggx_specular` on a (θ, φ) grid of the hemisphere."""
    th = (np.arange(n) + 0.5) / n * (math.pi / 2)
    ph = (np.arange(2 * n) + 0.5) / (2 * n) * (2 * math.pi)
    TH, PH = (a.ravel() for a in np.meshgrid(th, ph, indexing="ij"))
    l = mi.Vector3f(*(mi.Float(v.astype(np.float32)) for v in
                      (np.sin(TH) * np.cos(PH), np.sin(TH) * np.sin(PH), np.cos(TH))))
    wo = mi.Vector3f(math.sqrt(1.0 - mu * mu), 0.0, mu)
    f = np.array(ggx_specular(mi.Vector3f(0.0, 0.0, 1.0), l, wo, mi.Float(rough), f0), np.float64)
    dw = (math.pi / 2 / n) * (2 * math.pi / (2 * n)) * np.sin(TH)
    return float(np.sum(f * np.cos(TH) * dw))


@pytest.mark.parametrize("ri, mj", [(20, 5), (12, 28), (31, 16), (8, 2)])
def test_the_table_is_the_lobes_directional_albedo(ri, mj):
    t = ggx_env_albedo_table(0.04)
    assert t.shape == (ENV_ALBEDO_SIZE, ENV_ALBEDO_SIZE) and t.dtype == np.float32
    r, mu = (ri + 0.5) / ENV_ALBEDO_SIZE, (mj + 0.5) / ENV_ALBEDO_SIZE
    assert t[ri, mj] == pytest.approx(_brute_albedo(mu, r, 0.04), rel=0.02)


def test_the_table_is_f0_head_on_and_rises_toward_grazing():
    t = ggx_env_albedo_table(0.04)
    # a smooth lobe seen head-on reflects F0 of the environment; at grazing angles much more
    assert t[0, -1] == pytest.approx(0.04, abs=0.004)
    assert t[0, 0] > 0.5 and np.all(np.diff(t[0]) < 1e-5)  # falls with μ (flat at the end)
    assert np.all((t >= 0) & (t <= 1))
    assert np.all(ggx_env_albedo_table(0.2) > t)  # more Fresnel, more reflection everywhere
    with pytest.raises(ValueError, match="f0"):
        ggx_env_albedo_table(1.5)


def _ramp_model(lights, specular=True):
    """σ falling along +z (the normal is +z everywhere), albedo 0.5, roughness ``ROUGH``."""
    z = -1.0 + (np.arange(R) + 0.5) * (2.0 / R)
    sigma = np.broadcast_to((50.0 * (1.0 - z))[:, None, None], (R, R, R)).astype(np.float32).copy()
    f = Field([-1] * 3, [1] * 3, sigma, albedo=np.full((R, R, R, 3), 0.5, np.float32),
              roughness=np.full((R, R, R), ROUGH, np.float32))
    return ShadingModel(f, lights, specular=specular, fit_sun=False)


def _colour(m, wo):
    _, col, _ = m.sample(mi.Point3f(0.05, -0.1, 0.0), mi.Vector3f(*wo))
    return np.array([col[0][0], col[1][0], col[2][0]], np.float64)


def _table_at(mu, rough):
    """Bilinear lookup of the table at texel-centred coordinates, clamped (as the model's)."""
    t = ggx_env_albedo_table(0.04).astype(np.float64)
    x = np.clip(mu * ENV_ALBEDO_SIZE - 0.5, 0, ENV_ALBEDO_SIZE - 1)
    y = np.clip(rough * ENV_ALBEDO_SIZE - 0.5, 0, ENV_ALBEDO_SIZE - 1)
    x0, y0 = int(x), int(y)
    x1, y1 = min(x0 + 1, ENV_ALBEDO_SIZE - 1), min(y0 + 1, ENV_ALBEDO_SIZE - 1)
    fx, fy = x - x0, y - y0
    return ((1 - fy) * ((1 - fx) * t[y0, x0] + fx * t[y0, x1]) + fy * ((1 - fx) * t[y1, x0] + fx * t[y1, x1]))


@pytest.mark.parametrize("theta", [0.0, 60.0, 85.0])
def test_the_lobe_reflects_a_constant_ambient(theta):
    m = _ramp_model([{"type": "constant", "radiance": [L_A] * 3}])
    wo = (math.sin(math.radians(theta)), 0.0, math.cos(math.radians(theta)))
    off = _colour(m, wo)
    assert off == pytest.approx(0.5 * L_A, rel=1e-4)  # the diffuse ambient only
    m.env_specular = True
    on = _colour(m, wo)
    want = _table_at(math.cos(math.radians(theta)), ROUGH) * L_A
    np.testing.assert_allclose(on - off, want, rtol=2e-3)
    m.specular = False  # no lobe, nothing to reflect with
    assert _colour(m, wo) == pytest.approx(off, rel=1e-6)


def test_the_lobe_reflects_the_environment_from_the_mirror_direction():
    # a fitted environment brighter toward +x: L(ω) = 0.3 + 0.2 ω_x
    K = sh_count(2)
    Y00, Y11 = sh_basis(np.array([0.0, 0.0, 1.0]), 2)[0], sh_basis(np.array([1.0, 0.0, 0.0]), 2)[3]
    env = np.zeros((K, 3), np.float32)
    env[0], env[3] = 0.3 / Y00, 0.2 / Y11
    m = _ramp_model([])
    m.set_params({"env": mi.Float(env.ravel())})
    m.env_specular = False
    th = math.radians(50.0)
    a, b = (math.sin(th), 0.0, math.cos(th)), (-math.sin(th), 0.0, math.cos(th))
    base = _colour(m, a), _colour(m, b)
    m.env_specular = True
    E = _table_at(math.cos(th), ROUGH)
    # seen from +x the mirror direction points to −x (dimmer), and the other way round
    np.testing.assert_allclose(_colour(m, a) - base[0], E * (0.3 - 0.2 * math.sin(th)), rtol=3e-3)
    np.testing.assert_allclose(_colour(m, b) - base[1], E * (0.3 + 0.2 * math.sin(th)), rtol=3e-3)


@pytest.mark.parametrize("rough, wo", [(0.0, (1.0, 0.0, 0.0)), (0.0, (0.0, 0.0, 1.0)), (1.0, (0.6, 0.0, -0.8))])
def test_gradients_stay_finite_at_the_tables_edges(rough, wo):
    m = _ramp_model([{"type": "constant", "radiance": [L_A] * 3}])
    m.env_specular = True
    rg = np.full((R, R, R, 1), rough, np.float32)
    t = mi.TensorXf(rg)
    dr.enable_grad(t)
    m.set_params({"roughness": t})
    _, col, _ = m.sample(mi.Point3f(0.05, -0.1, 0.0), mi.Vector3f(*wo))
    dr.backward(col[0] + col[1] + col[2])
    g = np.array(dr.grad(t))
    c = np.array([col[0][0], col[1][0], col[2][0]])
    assert np.isfinite(c).all() and np.isfinite(g).all()


def test_presets_and_fields_carry_the_switch():
    assert preset("default").env_specular and preset("fast").env_specular
    assert not preset("baseline").env_specular and not preset("baseline-fast").env_specular
    R2 = 4
    f = Field([-1] * 3, [1] * 3, np.full((R2, R2, R2), 5.0, np.float32),
              albedo=np.full((R2, R2, R2, 3), 0.5, np.float32), roughness=np.full((R2, R2, R2), 0.3, np.float32))
    f.meta = {"lights": [{"type": "constant", "radiance": [0.2] * 3}], "fit_config": {"env_specular": True}}
    assert ShadingModel.from_field(f).env_specular
    f.meta = {"lights": [{"type": "constant", "radiance": [0.2] * 3}], "fit_config": {}}
    assert not ShadingModel.from_field(f).env_specular  # fields fitted before it shade as they did


def test_sh_radiance_is_the_expansion_and_irradiance_its_convolution():
    rng = np.random.default_rng(3)
    d = rng.normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c = rng.normal(size=(sh_count(2), 3))
    Y = np.stack(sh_basis(d, 2), -1)                      # (50, 9)
    np.testing.assert_allclose(sh_radiance(c, d, 2), Y @ c, rtol=1e-10)
    L = constant_radiance_coeffs((0.2, 0.3, 0.4), 2)
    np.testing.assert_allclose(sh_radiance(L, d, 2), np.broadcast_to([0.2, 0.3, 0.4], (50, 3)), rtol=1e-6)
    np.testing.assert_allclose(sh_irradiance(L, d, 2), math.pi * np.broadcast_to([0.2, 0.3, 0.4], (50, 3)), rtol=1e-6)
    # the Dr.Jit path gives the numpy one
    v = mi.Vector3f(*(mi.Float(d[:, k].astype(np.float32)) for k in range(3)))
    got = sh_radiance([mi.Color3f(*(float(x) for x in row)) for row in c], v, 2)
    np.testing.assert_allclose(np.stack([np.array(got[i]) for i in range(3)], -1), Y @ c, rtol=1e-4, atol=1e-5)
