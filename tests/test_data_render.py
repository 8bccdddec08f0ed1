"""Scene loading, path-traced views and ground-truth AOVs against analytic values; the shipped scenes."""
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data import Camera, look_at
from npr_mi.data.groundtruth import ViewRenderer, bsdf_info, load_scene, material_table, render_gt

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def _ball_scene(bsdf=None, emitter=None, **extra):
    bsdf = bsdf or {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.3, 0.5, 0.7]}}
    d = {"type": "scene", "ball": {"type": "sphere", "radius": 1.0, "bsdf": bsdf}}
    if emitter:
        d["light"] = emitter
    d.update(extra)
    return mi.load_dict(d)


def test_gt_matches_analytic_sphere():
    cam = Camera(look_at([0.4, 0.3, 4.0]), 40, 32, np.radians(40))
    gt = render_gt(_ball_scene(), cam)
    o, d = cam.rays()
    b = np.sum(o * d, -1)
    disc = b * b - (np.sum(o * o, -1) - 1.0)
    inside, outside = disc > 1e-3, disc < -1e-3
    assert gt["mask"][inside].min() == 1 and gt["mask"][outside].max() == 0
    t = -b - np.sqrt(np.maximum(disc, 0))
    np.testing.assert_allclose(gt["depth"][inside], t[inside], atol=2e-4)
    n = o + t[..., None] * d
    np.testing.assert_allclose(gt["normal"][inside], n[inside], atol=2e-3)
    np.testing.assert_allclose(gt["albedo"][inside], np.tile([0.3, 0.5, 0.7], (inside.sum(), 1)), atol=1e-6)
    assert np.all(gt["roughness"][inside] == 1.0)  # diffuse
    for k in ("albedo", "depth", "normal", "roughness"):
        assert np.all(gt[k][outside] == 0), k
        assert np.all(np.isfinite(gt[k])), k


def test_gt_normal_faces_the_camera_from_behind():
    scene = mi.load_dict({"type": "scene", "plane": {"type": "rectangle"}})  # normal +z
    front = render_gt(scene, Camera(look_at([0, 0, 3]), 16, 16, np.radians(30)))
    back = render_gt(scene, Camera(look_at([0, 0, -3]), 16, 16, np.radians(30)))
    assert front["mask"].all() and back["mask"].all()
    np.testing.assert_allclose(front["normal"][..., 2], 1.0, atol=1e-6)
    np.testing.assert_allclose(back["normal"][..., 2], -1.0, atol=1e-6)


def test_roughness_map_follows_each_shapes_material():
    scene = mi.load_dict({
        "type": "scene",
        "left": {"type": "sphere", "center": [-1.1, 0, 0], "radius": 0.8,
                 "bsdf": {"type": "roughplastic", "alpha": 0.16}},
        "right": {"type": "sphere", "center": [1.1, 0, 0], "radius": 0.8,
                  "bsdf": {"type": "principled", "roughness": 0.7}},
    })
    cam = Camera(look_at([0, 0, 5]), 48, 24, np.radians(50))
    r = render_gt(scene, cam)["roughness"]
    np.testing.assert_allclose(np.unique(r[:, :24][r[:, :24] > 0]), [0.4], atol=1e-6)
    np.testing.assert_allclose(np.unique(r[:, 24:][r[:, 24:] > 0]), [0.7], atol=1e-6)


def test_bsdf_info_conventions():
    def info(d):
        return bsdf_info(mi.load_dict(d))
    assert info({"type": "diffuse"}) == {"bsdf": "SmoothDiffuse", "roughness": 1.0, "diffuse": True}
    assert info({"type": "twosided", "b": {"type": "diffuse"}})["diffuse"]
    assert info({"type": "roughconductor", "alpha": 0.25})["roughness"] == pytest.approx(0.5)
    assert info({"type": "plastic"})["roughness"] == 0.0
    assert not info({"type": "twosided", "b": {"type": "roughplastic"}})["diffuse"]


def test_straight_alpha_colour_under_uniform_light():
    # a convex diffuse object under uniform radiance L reflects exactly albedo * L, at every pixel
    # it covers, edge pixels included once alpha is divided out
    scene = _ball_scene(bsdf={"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}},
                        emitter={"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}})
    cam = Camera(look_at([0, 0, 3.2]), 32, 32, np.radians(45))
    img = ViewRenderer(scene, spp=64, max_depth=2).render(cam, seed=1)
    a = img[..., 3]
    inner, edge = a > 0.999, (a > 0.1) & (a < 0.9)
    assert inner.sum() > 200 and edge.sum() > 20
    assert abs(img[..., :3][inner].mean() - 0.5) < 0.01
    assert abs(img[..., :3][edge].mean() - 0.5) < 0.03
    assert np.all(img[a == 0][:, :3] == 0)  # transparent background


def test_renders_are_seeded():
    scene = _ball_scene(emitter={"type": "constant"})
    cam = Camera(look_at([0, 0, 3.2]), 24, 24, np.radians(45))
    r = ViewRenderer(scene, spp=2)
    a, b, c = r.render(cam, seed=3), r.render(cam, seed=3), r.render(cam, seed=4)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.01
    # the reused sensor really moves
    away = r.render(Camera(look_at([0, 0, 3.2], [0, 5, 3.2]), 24, 24, np.radians(45)), seed=3)
    assert a[..., 3].max() == 1 and away[..., 3].max() == 0
    np.testing.assert_array_equal(r.render(cam, seed=3), a)


def test_load_scene_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.xml"):
        load_scene(tmp_path / "missing.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text('<scene version="3.0.0"><shape type="no_such_plugin"/></scene>')
    with pytest.raises(ValueError, match="bad.xml") as e:
        load_scene(bad)
    assert "\n" not in str(e.value)
    empty = tmp_path / "empty.xml"
    empty.write_text('<scene version="3.0.0"><emitter type="constant"/></scene>')
    with pytest.raises(ValueError, match="empty.xml: the scene has no shape"):
        load_scene(empty)
    dark = tmp_path / "dark.xml"
    dark.write_text('<scene version="3.0.0"><shape type="sphere"/></scene>')
    with pytest.raises(ValueError, match="dark.xml: the scene has no emitter") as e:
        load_scene(dark)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("name", ["spot", "fandisk", "primitives", "bunny"])
def test_shipped_scenes_are_normalised_and_lit(name):
    from npr_mi.data.lights import scene_lights

    scene = load_scene(SCENES / f"{name}.xml")
    bb = scene.bbox()
    lo, hi = np.array(bb.min), np.array(bb.max)
    np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-3)
    assert (hi - lo).max() == pytest.approx(2.0, abs=2e-3)
    types = {l["type"] for l in scene_lights(scene)}
    assert types & {"directional", "point", "envmap"}
    assert "constant" in types or "envmap" in types
    mats = material_table(scene)
    assert mats and all(0 <= m["roughness"] <= 1 for m in mats)
    if name == "primitives":
        assert len(mats) == 3 and len({m["bsdf"] for m in mats}) == 3


def test_one_shipped_scene_has_an_environment_map():
    from npr_mi.data.lights import scene_lights

    kinds = [{l["type"] for l in scene_lights(load_scene(p))} for p in sorted(SCENES.glob("*.xml"))]
    assert any("envmap" in k for k in kinds)


def test_a_render_mitsuba_wound_down_on_ctrl_c_raises_keyboard_interrupt():
    """Ctrl-C during ``mi.render`` reaches Mitsuba's own handler, which ends the render early and
    returns: the renderer asks the integrator (``should_stop``) and raises KeyboardInterrupt
    rather than hand on an incomplete image (``npr-mi dataset`` then exits 130, cleaned up)."""
    class Flat(mi.SamplingIntegrator):  # a stand-in whose should_stop says what Mitsuba's would
        stopped = False

        def __init__(self, props=mi.Properties()):
            super().__init__(props)

        def sample(self, scene, sampler, ray, medium=None, active=True):
            return mi.Spectrum(0.25), mi.Bool(active), []

        def should_stop(self):
            return self.stopped

    r = ViewRenderer(_ball_scene(emitter={"type": "constant"}), spp=4)
    r.integrator = Flat()
    cam = Camera(look_at([0, 0, 3.2]), 8, 8, np.radians(45))
    assert np.allclose(r.render(cam)[..., :3][r.render(cam)[..., 3] > 0], 0.25)
    r.integrator.stopped = True
    with pytest.raises(KeyboardInterrupt):
        r.render(cam)
