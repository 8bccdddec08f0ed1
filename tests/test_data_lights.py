"""Light descriptions: read from Mitsuba scenes, JSON round trip, back to Mitsuba."""
import json

import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data.exr import read_exr, write_exr
from npr_mi.data.lights import light_to_mitsuba, read_lights, scene_lights, write_lights

SPHERE = {"type": "sphere", "bsdf": {"type": "diffuse"}}


def _scene(**emitters):
    return mi.load_dict({"type": "scene", "ball": SPHERE, **emitters})


def test_directional_point_constant_are_described_exactly():
    d = np.array([1.0, -2.0, 0.5])
    scene = _scene(
        sun={"type": "directional", "direction": d.tolist(), "irradiance": {"type": "rgb", "value": [3, 2, 1]}},
        lamp={"type": "point", "position": [0.5, 4.0, -1.0], "intensity": {"type": "rgb", "value": [10, 20, 30]}},
        sky={"type": "constant", "radiance": {"type": "rgb", "value": [0.1, 0.2, 0.3]}},
    )
    by_type = {l["type"]: l for l in scene_lights(scene)}
    assert set(by_type) == {"directional", "point", "constant"}
    np.testing.assert_allclose(by_type["directional"]["direction"], d / np.linalg.norm(d), atol=1e-6)
    np.testing.assert_allclose(by_type["directional"]["irradiance"], [3, 2, 1], rtol=1e-6)
    np.testing.assert_allclose(by_type["point"]["position"], [0.5, 4.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(by_type["point"]["intensity"], [10, 20, 30], rtol=1e-6)
    np.testing.assert_allclose(by_type["constant"]["radiance"], [0.1, 0.2, 0.3], rtol=1e-6)


def test_json_and_mitsuba_round_trip(tmp_path):
    scene = _scene(
        sun={"type": "directional", "direction": [0.3, -1, 0.2], "irradiance": {"type": "rgb", "value": [2, 2, 2]}},
        lamp={"type": "point", "position": [1, 2, 3], "intensity": {"type": "rgb", "value": [5, 6, 7]}},
    )
    lights = scene_lights(scene)
    write_lights(tmp_path / "lights.json", lights)
    back = read_lights(tmp_path / "lights.json")
    assert back == json.loads(json.dumps(lights))
    rebuilt = _scene(**{f"e{i}": light_to_mitsuba(l) for i, l in enumerate(back)})
    again = sorted(scene_lights(rebuilt), key=lambda l: l["type"])
    for a, b in zip(again, sorted(lights, key=lambda l: l["type"])):
        for k in ("direction", "irradiance", "position", "intensity"):
            if k in b:
                np.testing.assert_allclose(a[k], b[k], atol=1e-6)


def test_envmap_is_exported_unpadded_and_reloads(tmp_path):
    rng = np.random.default_rng(0)
    env = rng.random((8, 16, 3), dtype=np.float32)
    write_exr(tmp_path / "env.exr", {"": env})
    scene = _scene(env={"type": "envmap", "filename": str(tmp_path / "env.exr"), "scale": 2.0})
    out = tmp_path / "ds"
    out.mkdir()
    (light,) = scene_lights(scene, out_dir=out, scene_dir=tmp_path)
    assert light["type"] == "envmap" and light["scale"] == pytest.approx(2.0)
    np.testing.assert_allclose(read_exr(out / light["filename"])[""], env, atol=1e-6)
    # without the source file the pixels come from Mitsuba's (padded) data
    (tmp_path / "env.exr").unlink()
    out2 = tmp_path / "ds2"
    out2.mkdir()
    (light2,) = scene_lights(scene, out_dir=out2)
    np.testing.assert_allclose(read_exr(out2 / light2["filename"])[""], env, atol=1e-6)
    rebuilt = _scene(env=light_to_mitsuba(light2, root=out2))
    assert rebuilt.environment() is not None


def test_bad_lights_json_names_the_file(tmp_path):
    p = tmp_path / "lights.json"
    p.write_text("[{\"type\": \"point\"")
    with pytest.raises(ValueError, match="lights.json"):
        read_lights(p)
    p.write_text(json.dumps([{"type": "point", "position": [0, 0, 0]}]))
    with pytest.raises(ValueError, match="intensity"):
        read_lights(p)
