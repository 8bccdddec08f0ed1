"""Fits with the lights hidden: the light regularisers, the stage-0 light estimate, the fitted
lights saved in the field, and `eval` / `render` with ``--light fitted``."""
import dataclasses
import json
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.cli import main
from npr_mi.data import DatasetConfig
from npr_mi.eval import evaluate
from npr_mi.field.io import load_field
from npr_mi.field.sh import sh_basis
from npr_mi.fit import fit, fit_data
from npr_mi.fit import losses
from npr_mi.fit.config import preset
from npr_mi.fit.params import estimate_lights
from npr_mi.fit.hull import hull_density, visual_hull
from npr_mi.shading.lights import fitted_light

from helpers import sphere_dataset

#: The sun of helpers.sphere_scene_xml (the direction its light travels) and its irradiance.
SUN_TRAVEL = np.array([-0.4, -0.8, -0.45])
SUN_E = 3.0


def _grad(fn, x: np.ndarray):
    """Value and gradient of ``fn(mi.Float)`` at ``x`` by Dr.Jit's reverse mode."""
    v = mi.Float(x.astype(np.float32))
    dr.enable_grad(v)
    out = fn(v)
    dr.backward(out)
    return float(out[0]), np.array(dr.grad(v), np.float64)


def _fd(fn_np, x: np.ndarray, h: float = 1e-5) -> np.ndarray:
    """Central finite differences of a float64 numpy function."""
    g = np.zeros_like(x)
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        g[i] = (fn_np(x + e) - fn_np(x - e)) / (2 * h)
    return g


# --- loss terms against closed forms and finite differences -----------------------
def _negativity_np(env):
    Y = np.stack(sh_basis(losses.fibonacci_sphere(losses.ENV_DIRECTIONS), 2), -1)  # (n, 9)
    L = Y @ env.reshape(9, 3)  # (n, 3) radiance per direction
    return float(np.sum(np.mean(np.minimum(L, 0.0) ** 2, axis=0)))


def test_fibonacci_directions_are_unit_and_balanced():
    d = losses.fibonacci_sphere(64)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    assert np.abs(d.mean(0)).max() < 0.02  # spread evenly: their mean is near the centre


def test_env_negativity_matches_closed_form_and_finite_differences():
    rng = np.random.default_rng(1)
    env = rng.normal(0.0, 0.6, 27)
    env[0:3] = 0.3  # a weak constant band: the higher bands make it negative somewhere
    val, g = _grad(lambda v: losses.env_negativity(v, 2), env)
    assert val > 1e-3
    assert val == pytest.approx(_negativity_np(env), rel=1e-4)
    np.testing.assert_allclose(g, _fd(_negativity_np, env), rtol=2e-3, atol=1e-5)
    # a constant positive environment emits everywhere: no penalty, no gradient
    pos = np.zeros(27)
    pos[0:3] = 1.0
    val0, g0 = _grad(lambda v: losses.env_negativity(v, 2), pos)
    assert val0 == 0.0 and np.all(g0 == 0.0)


def test_env_directional_is_band_energy_over_constant_band():
    rng = np.random.default_rng(2)
    env = rng.normal(0.0, 0.5, 27)
    c = env.reshape(9, 3)
    dc, hi = float(np.sum(c[0] ** 2)), float(np.sum(c[1:] ** 2))
    val, g = _grad(lambda v: losses.env_directional(v, 2), env)
    assert val == pytest.approx(hi / dc, rel=1e-4)
    # gradient-stopped denominator: d/dc_k = 2 c_k / |c_0|² for k >= 1, nothing on the constant band
    want = np.concatenate([np.zeros(3), 2.0 * c[1:].ravel() / dc])
    np.testing.assert_allclose(g, want, rtol=1e-4, atol=1e-6)
    # scale-free: the same ratio for a 1e6 times brighter environment
    assert float(losses.env_directional(mi.Float((1e6 * env).astype(np.float32)), 2)[0]) == \
        pytest.approx(hi / dc, rel=1e-4)


def test_env_directional_of_one_band_leaves_the_other_free():
    """A sky's gradient is band 1 (a hemisphere's band 2 is zero); a sun's lobe also fills band 2."""
    rng = np.random.default_rng(4)
    env = rng.normal(0.0, 0.5, 27)
    c = env.reshape(9, 3)
    dc = float(np.sum(c[0] ** 2))
    for bands, ks in (((1,), slice(1, 4)), ((2,), slice(4, 9))):
        val, g = _grad(lambda v: losses.env_directional(v, 2, bands=bands), env)
        assert val == pytest.approx(float(np.sum(c[ks] ** 2)) / dc, rel=1e-4)
        want = np.zeros((9, 3))
        want[ks] = 2.0 * c[ks] / dc
        np.testing.assert_allclose(g, want.ravel(), rtol=1e-4, atol=1e-6)
    # an environment of bands 0 and 1 only (a sky brighter at the zenith) costs nothing on band 2
    sky = np.zeros(27)
    sky[0:3], sky[3:6] = 1.0, 0.7
    assert _grad(lambda v: losses.env_directional(v, 2, bands=(2,)), sky)[0] == 0.0
    assert _grad(lambda v: losses.env_directional(v, 2, bands=(1,)), sky)[0] == pytest.approx(0.49)
    with pytest.raises(ValueError, match="bands"):
        losses.env_directional(mi.Float(env.astype(np.float32)), 2, bands=(3,))


def _chroma_np(t):
    t = t / np.max(np.abs(t))
    return float(np.sum((t - t.mean()) ** 2) / (t.mean() ** 2 + losses.LIGHT_EPS))


def _white_np(x):
    return _chroma_np(x[0:3]) + _chroma_np(x[27:30])  # the constant band and the sun, each


def test_white_balance_matches_closed_form_and_finite_differences():
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(0.5, 2.0, 27), [1.0, 2.0, 3.5]])
    fn = lambda v: losses.light_white_balance(dr.gather(mi.Float, v, mi.UInt32(np.arange(27))),  # noqa: E731
                                              dr.gather(mi.Float, v, mi.UInt32(np.arange(27, 30))))
    val, g = _grad(fn, x)
    assert val > 0.05 and val == pytest.approx(_white_np(x), rel=1e-4)
    np.testing.assert_allclose(g, _fd(_white_np, x), rtol=2e-3, atol=1e-5)
    grey = np.concatenate([np.ones(27), [2.0, 2.0, 2.0]])
    assert _grad(fn, grey)[0] == pytest.approx(0.0, abs=1e-10)
    # a warm environment and a cool sun that add up to grey are still coloured lights
    x = np.concatenate([[1.0, 0.5, 0.2], np.zeros(24), [0.2, 0.7, 1.0]])
    assert _grad(fn, x)[0] == pytest.approx(_white_np(x), rel=1e-4) and _white_np(x) > 0.3


@pytest.mark.parametrize("scale", [0.0, 1e-30, 1e12])
def test_light_terms_stay_finite_on_zero_and_extreme_lights(scale):
    env = mi.Float((scale * np.linspace(-1, 1, 27)).astype(np.float32))
    sun = mi.Float((scale * np.array([1.0, 0.5, 0.0])).astype(np.float32))
    dr.enable_grad(env, sun)
    total = losses.env_directional(env, 2) + losses.light_white_balance(env, sun)
    dr.backward(total)
    assert np.isfinite(total[0])
    assert np.all(np.isfinite(np.array(dr.grad(env)))) and np.all(np.isfinite(np.array(dr.grad(sun))))
    assert np.isfinite(float(losses.env_negativity(env, 2)[0])) or scale > 1e10  # squares of 1e12 overflow
    with pytest.raises(ValueError, match="env"):
        losses.env_negativity(mi.Float([1.0, 2.0]), 2)


def test_fitted_light_from_sun_and_from_environment():
    sun = fitted_light({"sun_dir": [0.0, 2.0, 0.0]})
    assert sun.kind == "directional" and sun.vector == pytest.approx((0.0, -1.0, 0.0))
    env = np.zeros((9, 3))
    env[0] = 1.0
    env[3] = 0.5  # Y_11 ∝ x: brightest toward +x, so the light travels along -x
    got = fitted_light({"env": env.ravel().tolist()})
    assert got.vector == pytest.approx((-1.0, 0.0, 0.0))
    for meta in ({}, {"lights": [{"type": "directional"}]}, {"env": [1.0, 1.0, 1.0]}):
        with pytest.raises(ValueError, match="light: 'fitted'"):
            fitted_light(meta)


def test_specular_lobe_is_bounded_near_roughness_zero():
    from npr_mi.field.grid import Field
    from npr_mi.field.shading_model import SPEC_COS_MAX, ShadingModel, ggx_specular

    R = 8
    sigma = np.full((R, R, R), 50.0, np.float32)
    f = Field([-1, -1, -1], [1, 1, 1], sigma, albedo=np.full((R, R, R, 3), 0.5, np.float32),
              roughness=np.zeros((R, R, R), np.float32))
    m = ShadingModel(f, [{"type": "directional", "direction": [0, 0, -1], "irradiance": 3.0}], specular=True)
    # the normal of a uniform σ is undefined (the fallback ω_o): light, view and normal coincide
    p = mi.Point3f(0.1, 0.2, 0.3)
    wo = mi.Vector3f(0.0, 0.0, 1.0)
    peak = ggx_specular(wo, wo, wo, mi.Float(0.0), 0.04)
    assert float(peak[0]) > 50 * SPEC_COS_MAX  # what the bound guards against
    _, col, _ = m.sample(p, wo)
    c = np.array([col[0][0], col[1][0], col[2][0]])
    assert np.all(np.isfinite(c)) and c.max() <= 0.5 * 3.0 / math.pi + SPEC_COS_MAX * 3.0 + 1e-4
    assert c.max() > 0.9 * SPEC_COS_MAX * 3.0  # the clamped peak itself


# --- fits with the lights hidden ---------------------------------------------------
@pytest.fixture(scope="module")
def hidden(tmp_path_factory):
    root = tmp_path_factory.mktemp("hidden")
    ds = sphere_dataset(root, DatasetConfig(views=16, test_views=2, res=64, spp=4))
    cfg = preset("fast", resolutions=(16, 32), iterations=(25, 25), batch_rays=2048)
    out = root / "hidden.npz"
    fit(ds, out, config=cfg, hide_lights=True)
    known = root / "known.npz"
    fit(ds, known, config=cfg.replace(iterations=(2, 2)))
    return ds, out, known


def test_light_estimate_finds_the_sun(hidden):
    ds = hidden[0]
    data = fit_data(ds, hide_lights=True)
    hull = visual_hull(data.cameras, data.images[..., 3], data.bbox_min, data.bbox_max, 32, 0.5)
    est = estimate_lights(data, hull_density(hull, 40.0), 2, sun=True)
    toward = -SUN_TRAVEL / np.linalg.norm(SUN_TRAVEL)
    angle = math.degrees(math.acos(float(np.clip(est["sun_dir"] @ toward, -1, 1))))
    assert angle < 12.0, (est["sun_dir"], toward)
    # grey lights; the sun is the stronger part (the scene: E = 3 and ambient π·0.25; albedo 0.45 vs 0.5)
    assert np.ptp(est["sun_E"]) == 0 and 1.0 < est["sun_E"][0] < 6.0
    assert est["env"][0] > 0 and np.all(est["env"][3:] == 0)
    # black pixels: nothing to estimate from, no NaN -- the fit then starts from the fixed lights
    data.images[..., :3] = 0.0
    assert estimate_lights(data, hull_density(hull, 40.0), 2, sun=True) is None


def test_hidden_light_fit_saves_finite_lights(hidden):
    _, out, _ = hidden
    m = load_field(out).meta
    assert m["lights"] == []
    env, sun_dir, sun_E = (np.asarray(m[k]) for k in ("env", "sun_dir", "sun_E"))
    assert env.shape == (27,) and sun_dir.shape == (3,) and sun_E.shape == (3,)
    assert np.all(np.isfinite(env)) and np.all(np.isfinite(sun_dir)) and np.all(np.isfinite(sun_E))
    assert np.linalg.norm(sun_dir) == pytest.approx(1.0, abs=1e-4) and np.all(sun_E >= 0)
    toward = -SUN_TRAVEL / np.linalg.norm(SUN_TRAVEL)
    assert sun_dir @ toward > math.cos(math.radians(25))  # still near the real sun after the fit


def test_evaluate_with_fitted_lights_differs_from_dataset_lights(hidden):
    ds, out, _ = hidden
    rep_d = evaluate(out, ds, max_views=1)
    rep_f = evaluate(out, ds, max_views=1, lights="fitted")
    assert rep_d["lights"] == rep_d["settings"]["lights"] == "dataset"
    assert rep_f["lights"] == rep_f["settings"]["lights"] == "fitted"
    assert np.isfinite(rep_f["psnr"]) and rep_f["psnr"] > 15.0
    assert rep_f["psnr"] != rep_d["psnr"]
    # the geometry and albedo AOVs do not depend on the lights
    assert rep_f["normal_mae_deg"] == rep_d["normal_mae_deg"] and rep_f["mask_iou"] == rep_d["mask_iou"]
    with pytest.raises(ValueError, match="lights: expected one of"):
        evaluate(out, ds, lights="sun")


def test_eval_verb_light_fitted(hidden, tmp_path, capsys):
    ds, out, _ = hidden
    rep = tmp_path / "r.json"
    assert main(["--quiet", "eval", str(out), str(ds), "--max-views", "1", "--light", "fitted",
                 "--json", str(rep)]) == 0
    assert "lights: fitted" in capsys.readouterr().out
    d = json.loads(rep.read_text())
    assert d["lights"] == "fitted" and d["settings"]["lights"] == "fitted"
    assert main(["--quiet", "eval", str(out), str(ds), "--max-views", "1", "--light", "dataset"]) == 0
    assert "lights: dataset" in capsys.readouterr().out
    # a dataset without lights.json: the fitted lights by default, and --light dataset refused
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(ds, bare)
    (bare / "lights.json").unlink()
    assert main(["--quiet", "eval", str(out), str(bare), "--max-views", "1"]) == 0
    assert "lights: fitted" in capsys.readouterr().out
    assert main(["--quiet", "eval", str(out), str(bare), "--max-views", "1", "--light", "dataset"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "argument --light: DATASET" in err[0]


def test_render_light_fitted_uses_the_fitted_sun(hidden, tmp_path):
    _, out, _ = hidden
    sun = np.asarray(load_field(out).meta["sun_dir"], np.float64)
    d = tmp_path / "r"
    assert main(["--quiet", "render", str(out), "--style", "gooch", "--light", "fitted", "--views", "orbit:1",
                 "--res", "24", "--out", str(d)]) == 0
    spec = json.loads((d / "render.json").read_text())["light"]
    assert spec.startswith("dir:")
    travel = np.array([float(x) for x in spec[4:].split(",")])
    np.testing.assert_allclose(travel, -sun / np.linalg.norm(sun), atol=1e-6)
    # a different light gives a different picture
    d2 = tmp_path / "h"
    assert main(["--quiet", "render", str(out), "--style", "gooch", "--views", "orbit:1", "--res", "24",
                 "--out", str(d2)]) == 0
    from npr_mi.images import read_png

    assert np.abs(read_png(d / "gooch_000.png") - read_png(d2 / "gooch_000.png")).max() > 0.05


def test_light_fitted_without_fitted_lights_is_one_line_error(hidden, tmp_path, capsys):
    ds, _, known = hidden
    d = tmp_path / "r"
    assert main(["--quiet", "render", str(known), "--light", "fitted", "--out", str(d)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("npr-mi: error: argument --light: FIT") and "hide-lights" in err[0]
    assert not d.exists() or not any(d.iterdir())
    # a known-light field carries the lights it was fitted with: eval --light fitted shades with them
    rep = evaluate(known, ds, max_views=1, lights="fitted")
    assert rep["lights"] == "fitted" and rep["psnr"] == pytest.approx(evaluate(known, ds, max_views=1)["psnr"])


def _band_energy(path) -> tuple:
    c = np.asarray(load_field(path).meta["env"]).reshape(9, 3)
    e = (c ** 2).sum(1)
    return e[1:4].sum() / e[0], e[4:].sum() / e[0]


def test_env_gradient_weight_reaches_the_fit(hidden, tmp_path):
    """The fitting presets leave band 1 free (the fit uses it); a large ``env_gradient`` holds it."""
    ds, out, _ = hidden
    cfg = preset("fast", resolutions=(16, 32), iterations=(25, 25), batch_rays=2048)
    held = tmp_path / "held.npz"
    fit(ds, held, config=cfg.replace(weights=dataclasses.replace(cfg.weights, env_gradient=100.0)),
        hide_lights=True)
    free_b1, _ = _band_energy(out)
    held_b1, held_b2 = _band_energy(held)
    assert preset("fast").weights.env_gradient == 0.0 and free_b1 > 1e-3
    assert held_b1 < 0.05 * free_b1 and np.isfinite(held_b2)
