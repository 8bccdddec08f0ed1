"""The NPR light model: spellings, Mitsuba emitters, directions L."""
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest

from npr_mi.shading.lights import (HEADLIGHT, Light, light_from_emitter, light_from_props,
                                   light_from_scene, parse_light)


def test_parse_spellings_and_round_trip():
    p = parse_light("point:1,2.5,-3")
    assert p == Light("point", (1.0, 2.5, -3.0))
    d = parse_light(" dir: 0, -2, 0 ")
    assert d.kind == "directional" and np.allclose(d.vector, (0, -1, 0))
    assert parse_light("directional:1,0,0").vector == (1.0, 0.0, 0.0)
    assert parse_light("headlight") is HEADLIGHT and parse_light(None) is HEADLIGHT
    for light in (p, d, HEADLIGHT):
        assert parse_light(light.spec()) == light


@pytest.mark.parametrize("spec,msg", [
    ("spot:1,2,3", "unknown kind 'spot'"),
    ("area", "unknown kind"),
    ("point:1,2", "three numbers"),
    ("point:1,2,x", "three numbers"),
    ("dir:0,0,0", "must not be zero"),
    ("point:1,inf,0", "finite"),
    ("headlight:1,2,3", "no coordinates"),
])
def test_parse_errors_name_light(spec, msg):
    with pytest.raises(ValueError, match=f"^light: .*{msg}"):
        parse_light(spec)


def _dirs(light, p, v):
    out = light.to_light(mi.Point3f(*p.T.astype(np.float32)), mi.Vector3f(*v.T.astype(np.float32)))
    return np.array(out).T


def test_to_light_directions():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(16, 3))
    v = rng.normal(size=(16, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    pos = np.array([2.0, -1.0, 3.0])
    l = _dirs(parse_light("point:2,-1,3"), p, v)
    ref = (pos - p) / np.linalg.norm(pos - p, axis=1, keepdims=True)
    np.testing.assert_allclose(l, ref, atol=1e-5)
    l = _dirs(parse_light("dir:0,-3,4"), p, v)  # travels along d: L = -d/|d|
    np.testing.assert_allclose(l, np.tile([0, 0.6, -0.8], (16, 1)), atol=1e-6)
    np.testing.assert_allclose(_dirs(HEADLIGHT, p, v), v, atol=1e-6)
    # a point light sitting on the surface point falls back to V, no NaN
    l = _dirs(parse_light("point:0,0,0"), np.zeros((1, 3)), np.array([[0, 1.0, 0]]))
    np.testing.assert_allclose(l, [[0, 1, 0]])


def test_lights_from_emitters_and_props():
    scene = mi.load_dict({
        "type": "scene",
        "a": {"type": "constant"},
        "b": {"type": "directional", "direction": [1.0, -1.0, 0.0]},
        "c": {"type": "point", "position": [1.0, 2.0, 3.0]},
    })
    kinds = {e.class_name(): e for e in scene.emitters()}
    assert light_from_emitter(kinds["PointLight"]) == Light("point", (1.0, 2.0, 3.0))
    d = light_from_emitter(kinds["DirectionalEmitter"])
    assert d.kind == "directional" and np.allclose(d.vector, np.array([1, -1, 0]) / np.sqrt(2), atol=1e-6)
    with pytest.raises(ValueError, match="ConstantBackgroundEmitter"):
        light_from_emitter(kinds["ConstantBackgroundEmitter"])
    assert light_from_scene(scene).kind in ("directional", "point")  # the constant one is skipped
    spot = mi.load_dict({"type": "spot", "to_world": mi.ScalarTransform4f().look_at([0, 4, 1], [0, 0, 0], [0, 1, 0])})
    assert np.allclose(light_from_emitter(spot).vector, (0, 4, 1), atol=1e-6)
    assert light_from_scene(mi.load_dict({"type": "scene"})) is HEADLIGHT

    props = mi.Properties()
    assert light_from_props(props) is None
    props["light"] = "point:0,1,2"
    assert light_from_props(props) == Light("point", (0.0, 1.0, 2.0))
    props = mi.Properties()
    props["light_direction"] = mi.ScalarVector3f(0, 0, -1) if hasattr(mi, "ScalarVector3f") else [0, 0, -1]
    assert light_from_props(props).kind == "directional"
    props["light"] = "headlight"
    with pytest.raises(ValueError, match="only one"):
        light_from_props(props)


SKY = str(Path(__file__).resolve().parent.parent / "scenes" / "sky.exr")


def test_an_environment_map_falls_back_to_the_other_lights_or_the_headlight():
    from npr_mi.shading.lights import model_lights

    sun = {"type": "directional", "direction": [0, -1, 0], "irradiance": [3, 3, 3]}
    amb = {"type": "constant", "radiance": [0.2, 0.2, 0.2]}
    env = {"type": "envmap", "filename": "envmap.exr", "scale": 1.0}
    # the fitted model shades directional, point and constant lights; one envmap among them and
    # the fit estimates the environment itself (no lights given to the model)
    assert model_lights([sun, amb]) == [sun, amb]
    assert model_lights([sun, env]) is None and model_lights([env]) is None
    assert model_lights([]) is None and model_lights(None) is None
    # NPR shading of a mesh scene: the envmap is skipped for the first usable light ...
    with_sun = mi.load_dict({"type": "scene", "e": {"type": "envmap", "filename": SKY},
                             "s": {"type": "directional", "direction": [0.0, -1.0, 0.0]}})
    assert light_from_scene(with_sun) == Light("directional", (0.0, -1.0, 0.0))
    # ... and an envmap alone gives the default (the headlight)
    alone = mi.load_dict({"type": "scene", "e": {"type": "envmap", "filename": SKY}})
    assert light_from_scene(alone) is HEADLIGHT and light_from_scene(alone, default=None) is None


def test_npr_integrator_under_an_envmap_alone_shades_with_the_headlight():
    def render(light=None):
        integ = {"type": "npr"} if light is None else {"type": "npr", "light": light}
        return np.array(mi.render(mi.load_dict({
            "type": "scene", "integrator": integ, "e": {"type": "envmap", "filename": SKY},
            "s": {"type": "sphere", "bsdf": {"type": "blinn_phong", "albedo": {"type": "rgb", "value": [0.6, 0.4, 0.2]}}},
            "sensor": {"type": "perspective", "fov": 30, "film": {"type": "hdrfilm", "width": 16, "height": 16,
                                                                  "rfilter": {"type": "box"}},
                       "to_world": mi.ScalarTransform4f().look_at([0, 0, 5], [0, 0, 0], [0, 1, 0])}}), spp=1))

    img = render()
    np.testing.assert_allclose(img, render("headlight"), atol=1e-6)
    # the headlight: L = V = H, so a pixel is k_d·(0.1 + c) + 0.5·c^32 with c = N·V; c follows from
    # red − green = (0.6 − 0.4)·(0.1 + c), and blue must then be 0.2·(0.1 + c) + 0.5·c^32
    hit = np.abs(img - 1.0).max(-1) > 1e-6  # misses are the white background
    assert 50 < hit.sum() < 256
    c = (img[hit][:, 0] - img[hit][:, 1]) / 0.2 - 0.1
    assert c.min() > 0 and c.max() > 0.99
    np.testing.assert_allclose(img[hit][:, 2], 0.2 * (0.1 + c) + 0.5 * c ** 32, atol=2e-5)
    assert np.abs(img - render("dir:0,-1,0")).max() > 0.1  # the light really matters
