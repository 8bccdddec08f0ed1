"""Datasets: the layout we write, reading it and plain NeRF-synthetic folders, bad folders, atomic writes."""
import json
from dataclasses import replace
from pathlib import Path

import colour
import imageio.v3 as iio
import numpy as np
import pytest

from npr_mi.data import DatasetConfig, DatasetError, load_dataset, look_at, make_dataset
from npr_mi.data.exr import read_exr, write_exr

SCENES = Path(__file__).resolve().parents[1] / "scenes"
SMALL = DatasetConfig(views=3, test_views=2, res=32, spp=4, seed=7)


@pytest.fixture(scope="module")
def prim(tmp_path_factory):
    return make_dataset(SCENES / "primitives.xml", tmp_path_factory.mktemp("ds") / "prim", SMALL)


def test_layout_and_json_follow_nerf_synthetic(prim):
    meta = json.loads((prim / "meta.json").read_text())
    for split, n in (("train", 3), ("test", 2)):
        tf = json.loads((prim / f"transforms_{split}.json").read_text())
        assert tf["camera_angle_x"] == pytest.approx(np.radians(45))
        assert len(tf["frames"]) == n
        for i, fr in enumerate(tf["frames"]):
            assert fr["file_path"] == f"./{split}/r_{i}"
            img = iio.imread(prim / f"{split}/r_{i}.png")
            assert img.shape == (32, 32, 4) and img.dtype == np.uint8
            assert set(read_exr(prim / fr["gt"])) >= {"albedo", "depth", "normal", "roughness", "mask"}
            assert set(fr["lines"]) == {"silhouette", "crease", "border"}
        # framed around the scene's box, at the distance the fill chose (recorded in meta.json)
        cams = replace(SMALL, radius=meta["framing"]["radius"]).cameras(split, bbox=meta["bbox"])
        np.testing.assert_allclose([fr["transform_matrix"] for fr in tf["frames"]], [c.c2w for c in cams],
                                   atol=1e-6)
    lights = json.loads((prim / "lights.json").read_text())
    assert {l["type"] for l in lights} == {"point", "constant"}
    assert meta["scene"] == "primitives" and meta["all_diffuse"] is False
    assert meta["settings"]["seed"] == 7 and meta["splits"] == {"train": 3, "test": 2}
    assert not [p for p in prim.parent.iterdir() if p.name.startswith(".")]  # no temp left


def test_load_our_layout(prim):
    ds = load_dataset(prim, "train")
    assert ds.images.shape == (3, 32, 32, 4) and ds.images.dtype == np.float32
    assert len(ds.cameras) == 3 and ds.lights and ds.meta["scene"] == "primitives"
    g = ds.gt[0]
    assert g["albedo"].shape == (32, 32, 3) and g["silhouette"].dtype == bool
    # straight alpha: covered pixels are the ground-truth mask (up to edge pixels)
    alpha = ds.images[..., 3]
    mask = ds.gt_stack("mask")
    assert np.mean((alpha > 0.5) != (mask > 0.5)) < 0.03
    assert np.all(ds.images[..., :3][alpha == 0] == 0)
    # silhouettes lie on the mask boundary, depth is distance to the camera
    sil = ds.gt_stack("silhouette")
    assert sil.sum() > 20
    d = ds.gt_stack("depth")[mask > 0]
    R = ds.meta["framing"]["distance"]  # framed by fill: the distance it chose, recorded
    assert 2.0 < R < 6.0 and ds.meta["settings"]["radius"] is None
    centre = np.mean(ds.meta["bbox"], axis=0)
    np.testing.assert_allclose([np.linalg.norm(c.origin - centre) for c in ds.cameras], R, rtol=1e-5)
    assert R - np.sqrt(3) - 1e-3 < d.min() and d.max() < R + np.sqrt(3)
    n = ds.gt_stack("normal")[mask > 0]
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1, atol=1e-4)
    test = load_dataset(prim, "test")
    c = np.array([cam.origin for cam in test.cameras])
    assert np.ptp(c[:, 1]) < 1e-9  # an orbit at constant elevation


def test_dataset_is_reproducible(prim, tmp_path):
    again = make_dataset(SCENES / "primitives.xml", tmp_path / "again", SMALL)
    for f in ("train/r_1.png", "test/r_0.png", "train/r_2_silhouette.png", "transforms_train.json"):
        assert (prim / f).read_bytes() == (again / f).read_bytes(), f


def _tiny_sphere_scene(path: Path, centre):
    path.write_text(f"""<scene version="3.0.0">
  <shape type="sphere"><point name="center" x="{centre[0]}" y="{centre[1]}" z="{centre[2]}"/>
    <float name="radius" value="0.06"/><bsdf type="diffuse"/></shape>
  <emitter type="constant"/>
</scene>""")
    return path


def test_projection_lands_on_the_rendered_sphere(tmp_path):
    centre = np.array([0.45, -0.3, 0.2])
    scene = _tiny_sphere_scene(tmp_path / "dot.xml", centre)
    out = make_dataset(scene, tmp_path / "dot", DatasetConfig(views=3, test_views=1, res=64, spp=32), lines=False)
    ds = load_dataset(out, "train")
    for cam, img in zip(ds.cameras, ds.images):
        a = img[..., 3].astype(np.float64)
        ys, xs = np.mgrid[0:64, 0:64] + 0.5
        rendered = np.array([(a * xs).sum(), (a * ys).sum()]) / a.sum()
        px, depth = cam.project(centre[None])
        assert np.all(np.abs(px[0] - rendered) < 0.5), (px[0], rendered)


def _write_plain_nerf(root: Path, w=40, h=30, n=3, ext=False):
    """A NeRF-synthetic/Blender folder written with json + imageio only."""
    rng = np.random.default_rng(5)
    (root / "train").mkdir(parents=True)
    frames, pix, poses = [], [], []
    for i in range(n):
        c2w = look_at(rng.normal(size=3) * 2 + [0, 0, 4], rng.normal(size=3) * 0.1).tolist()
        img = rng.integers(0, 256, (h, w, 4), dtype=np.uint8)
        iio.imwrite(root / "train" / f"r_{i}.png", img)
        frames.append({"file_path": f"./train/r_{i}" + (".png" if ext else ""), "rotation": 0.01,
                       "transform_matrix": c2w})
        pix.append(img)
        poses.append(c2w)
    (root / "transforms_train.json").write_text(json.dumps({"camera_angle_x": 0.6911112070083618, "frames": frames}))
    return np.array(pix), np.array(poses)


@pytest.mark.parametrize("ext", [False, True])
def test_plain_nerf_dataset_loads_poses_focal_pixels(tmp_path, ext):
    pix, poses = _write_plain_nerf(tmp_path, ext=ext)
    ds = load_dataset(tmp_path)
    assert ds.gt is None and ds.lights is None
    assert ds.images.shape == (3, 30, 40, 4)
    np.testing.assert_allclose([c.c2w for c in ds.cameras], poses)
    for c in ds.cameras:
        assert (c.width, c.height) == (40, 30)
        assert c.focal == pytest.approx(0.5 * 40 / np.tan(0.5 * 0.6911112070083618))
    np.testing.assert_allclose(ds.images[..., 3], pix[..., 3] / 255.0, atol=1e-6)
    linear = colour.cctf_decoding(pix[..., :3] / 255.0, function="sRGB")
    np.testing.assert_allclose(ds.images[..., :3], linear, atol=1e-5)


def _expect(tmp_path, match, split="train"):
    with pytest.raises(DatasetError, match=match) as e:
        load_dataset(tmp_path, split)
    assert "\n" not in str(e.value)


def test_corrupt_or_incomplete_transforms_name_the_file(tmp_path):
    _write_plain_nerf(tmp_path)
    tf = tmp_path / "transforms_train.json"
    good = json.loads(tf.read_text())
    _expect(tmp_path, "transforms_test.json: no such file", split="test")
    tf.write_text(tf.read_text()[:50])
    _expect(tmp_path, "transforms_train.json: not valid JSON")
    tf.write_text(json.dumps({"frames": good["frames"]}))
    _expect(tmp_path, "transforms_train.json: missing 'camera_angle_x'")
    tf.write_text(json.dumps({"camera_angle_x": 0.7}))
    _expect(tmp_path, "transforms_train.json: missing or empty 'frames'")
    bad = json.loads(json.dumps(good))
    bad["frames"][1]["transform_matrix"] = [[1, 0, 0], [0, 1, 0]]
    tf.write_text(json.dumps(bad))
    _expect(tmp_path, r"transforms_train.json: frames\[1\].transform_matrix")
    bad = json.loads(json.dumps(good))
    del bad["frames"][2]["file_path"]
    tf.write_text(json.dumps(bad))
    _expect(tmp_path, r"frames\[2\] lacks 'file_path'")
    tf.write_text(json.dumps(good))
    (tmp_path / "train" / "r_1.png").unlink()
    _expect(tmp_path, "r_1.png: image of transforms_train.json frames\\[1\\] not found")


def test_images_of_the_wrong_size_name_the_image(tmp_path):
    _write_plain_nerf(tmp_path)
    iio.imwrite(tmp_path / "train" / "r_2.png", np.zeros((30, 41, 4), np.uint8))
    _expect(tmp_path, r"r_2.png: image is 41x30, expected 40x30")
    tf = tmp_path / "transforms_train.json"
    d = json.loads(tf.read_text())
    d.update(w=32, h=32)
    tf.write_text(json.dumps(d))
    _expect(tmp_path, r"r_0.png: image is 40x30, expected 32x32")
    (tmp_path / "train" / "r_0.png").write_bytes(b"\x89PNG garbage")
    _expect(tmp_path, r"r_0.png: not a readable image")


def test_ground_truth_of_the_wrong_size_is_rejected(prim, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(prim, copy)
    g = read_exr(copy / "test/r_1_gt.exr")
    write_exr(copy / "test/r_1_gt.exr", {k: v[:16] for k, v in g.items()})
    _expect(copy, r"r_1_gt.exr: layer '\w+' is 32x16, expected 32x32", split="test")
    assert load_dataset(copy, "test", gt=False).gt is None


def test_failure_midway_leaves_nothing(tmp_path, monkeypatch):
    import npr_mi.data.groundtruth as render

    calls = []

    def failing(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("boom")
        return real(*a, **k)

    real = render.render_gt
    monkeypatch.setattr(render, "render_gt", failing)
    with pytest.raises(RuntimeError, match="boom"):
        make_dataset(SCENES / "primitives.xml", tmp_path / "out", DatasetConfig(views=2, test_views=1, res=32, spp=4))
    assert list(tmp_path.iterdir()) == []


def test_existing_output_is_kept_unless_overwrite(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    cfg = DatasetConfig(views=1, test_views=1, res=32, spp=4)
    with pytest.raises(ValueError, match="out: exists and is not empty"):
        make_dataset(SCENES / "primitives.xml", out, cfg)
    assert (out / "keep.txt").read_text() == "mine"
    # --overwrite replaces only a folder npr-mi wrote, never unrelated files
    with pytest.raises(ValueError, match="--overwrite replaces only a dataset folder written by npr-mi"):
        make_dataset(SCENES / "primitives.xml", out, cfg, overwrite=True, lines=False)
    assert (out / "keep.txt").read_text() == "mine"
    ds = tmp_path / "ds"
    make_dataset(SCENES / "primitives.xml", ds, cfg, lines=False)
    first = (ds / "transforms_test.json").read_text()
    make_dataset(SCENES / "primitives.xml", ds, DatasetConfig(views=1, test_views=2, res=32, spp=4),
                 overwrite=True, lines=False)
    assert (ds / "transforms_test.json").read_text() != first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "out"]


@pytest.mark.parametrize("field,value", [("views", 0), ("test_views", 0), ("res", 4), ("spp", 0), ("seed", -1)])
def test_config_validation_names_the_option(field, value):
    with pytest.raises(ValueError, match="--" + field.replace("_", "-")):
        DatasetConfig(**{field: value}).validate()
