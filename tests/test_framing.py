"""`npr-mi dataset` frames a scene in its own units: cameras around its box, object filling the frame."""
import json
from pathlib import Path

import numpy as np
import pytest

from npr_mi.data import DatasetConfig, load_dataset, make_dataset
from npr_mi.data.cameras import frame_box

SPOT = Path(__file__).resolve().parents[1] / "scenes" / "spot.obj"
LIGHTS = """<emitter type="directional"><vector name="direction" value="-0.4, -0.8, -0.45"/>
    <rgb name="irradiance" value="3, 3, 3"/></emitter>"""


def _spot_xml(path, scale=1.0, offset=(0, 0, 0)):
    path.write_text(f"""<scene version="3.0.0">
  <shape type="obj"><string name="filename" value="{SPOT}"/>
    <transform name="to_world"><scale value="{scale}"/>
      <translate value="{', '.join(map(str, offset))}"/></transform>
    <bsdf type="diffuse"/></shape>
  {LIGHTS}
</scene>
""")
    return path


def _extent(mask):
    ys, xs = np.nonzero(mask > 0.5)
    return (np.ptp(xs) + 1) / mask.shape[1], (np.ptp(ys) + 1) / mask.shape[0]


def test_scaled_offset_scene_is_framed_like_the_normalised_one(tmp_path):
    cfg = DatasetConfig(views=6, test_views=2, res=48, spp=1, radius=3.4)
    scale, offset = 10.0, np.array([30.0, -5.0, 12.0])
    big = make_dataset(_spot_xml(tmp_path / "big.xml", scale, offset), tmp_path / "big", cfg, lines=False)
    unit = make_dataset(_spot_xml(tmp_path / "unit.xml"), tmp_path / "unit", cfg, lines=False)
    mb, mu = (json.loads((p / "meta.json").read_text()) for p in (big, unit))
    # the meta box is the scene's box, in the scene's units
    np.testing.assert_allclose(mb["bbox"], scale * np.array(mu["bbox"]) + offset, rtol=1e-5, atol=1e-4)
    centre, size = frame_box(*mb["bbox"])
    for split in ("train", "test"):
        db, du = load_dataset(big, split), load_dataset(unit, split)
        for cb, cu, gb, gu in zip(db.cameras, du.cameras, db.gt, du.gt):
            # cameras scale with the scene around its box's centre
            np.testing.assert_allclose(cb.origin, scale * cu.origin + offset, rtol=1e-6, atol=1e-6)
            assert np.linalg.norm(cb.origin - centre) == pytest.approx(3.4 * size, rel=1e-6)
            np.testing.assert_allclose(cb.c2w[:3, :3], cu.c2w[:3, :3], atol=1e-9)
            # the object fills the frame: 50-90 % of its width or height, never cut
            wb, hb = _extent(gb["mask"])
            assert 0.5 <= max(wb, hb) <= 0.9, (split, wb, hb)
            m = gb["mask"] > 0.5
            assert not (m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any())
            # same picture at both scales (up to the edge pixels of the 1-spp render)
            assert np.mean(m != (gu["mask"] > 0.5)) < 0.01
            np.testing.assert_allclose(gb["depth"][m], scale * gu["depth"][m], rtol=2e-3)


def test_fill_framing_makes_the_object_cover_the_asked_share(tmp_path):
    # without --radius the distance comes from the geometry: the median mask extent is the fill
    scale, offset = 7.0, np.array([-3.0, 12.0, 4.0])
    for fill in (0.7, 0.5):
        cfg = DatasetConfig(views=8, test_views=4, res=64, spp=1, fill=fill)
        out = make_dataset(_spot_xml(tmp_path / f"s{fill}.xml", scale, offset), tmp_path / f"s{fill}", cfg,
                           lines=False)
        meta = json.loads((out / "meta.json").read_text())
        assert meta["settings"]["radius"] is None and meta["framing"]["fill_median"] == pytest.approx(fill, abs=0.01)
        centre, size = frame_box(*meta["bbox"])
        ext = []
        for split in ("train", "test"):
            ds = load_dataset(out, split)
            for cam, g in zip(ds.cameras, ds.gt):
                assert np.linalg.norm(cam.origin - centre) == pytest.approx(meta["framing"]["distance"], rel=1e-6)
                m = g["mask"] > 0.5
                assert not (m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any()), (fill, split)
                ext.append(max(_extent(g["mask"])))
        # masks measured in pixels agree with the geometric fill within a pixel or two of 64
        assert np.median(ext) == pytest.approx(fill, abs=0.04), (fill, np.median(ext))
        assert meta["framing"]["radius"] * size == pytest.approx(meta["framing"]["distance"])
    # the same scene in other units and place gets the same distance in half-extents
    big_r = json.loads((tmp_path / "s0.5" / "meta.json").read_text())["framing"]["radius"]
    from npr_mi.data.framing import framing_distance, scene_points
    from npr_mi.data.groundtruth import load_scene

    sc = load_scene(_spot_xml(tmp_path / "u.xml"))
    _, _, r_unit = DatasetConfig(views=8, test_views=4, res=64, fill=0.5).frame(sc.bbox(), scene_points(sc))
    assert r_unit == pytest.approx(big_r, rel=1e-4)
    with pytest.raises(ValueError, match="fill"):
        framing_distance(np.ones((3, 3)), [np.eye(3)], np.zeros(3), 0.8, fill=1.2)
    with pytest.raises(ValueError, match="--fill"):
        DatasetConfig(fill=0.99).validate()


def test_fixed_radius_framing_of_a_normalised_scene_is_unchanged():
    # --radius R: cameras at R half-extents (the demo's framing: DEMO_RADIUS = 4.5)
    from npr_mi.demo import DEMO_RADIUS

    cfg = DatasetConfig(views=5, test_views=3, res=16, radius=DEMO_RADIUS)
    for split in ("train", "test"):
        for a, b in zip(cfg.cameras(split), cfg.cameras(split, bbox=[[-0.5, -1, -1], [0.5, 1, 1]])):
            np.testing.assert_allclose(a.c2w, b.c2w)
            assert np.linalg.norm(a.origin) == pytest.approx(4.5)
    cams = cfg.cameras("train", bbox=[[1, 2, 3], [1, 2, 7]])  # a flat box: its largest extent
    assert all(np.linalg.norm(c.origin - [1, 2, 5]) == pytest.approx(9.0) for c in cams)
    with pytest.raises(ValueError, match="bbox"):
        frame_box([0, 0, 0], [0, 0, 0])


@pytest.mark.parametrize("body,reason", [
    (LIGHTS, "no shape"),
    ('<shape type="sphere"><bsdf type="diffuse"/></shape>', "no emitter"),
])
def test_scene_without_shape_or_emitter_is_a_one_line_error(tmp_path, capsys, body, reason):
    from npr_mi.cli import main

    xml = tmp_path / "bad.xml"
    xml.write_text(f'<scene version="3.0.0">{body}</scene>')
    out = tmp_path / "out"
    assert main(["--quiet", "dataset", str(xml), str(out), "--views", "2", "--test-views", "1",
                 "--res", "8", "--spp", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("npr-mi: error:") and "bad.xml" in err[0] and reason in err[0]
    assert not out.exists() or not any(out.iterdir())
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]
