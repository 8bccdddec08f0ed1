"""Content-keyed reuse of datasets and fits (npr_mi.pipeline) on a tiny real scene, dataset and fit."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from npr_mi.data.dataset import DatasetConfig, load_dataset
from npr_mi.fit import fit_data, fit_field
from npr_mi.fit.checkpoint import checkpoint_path
from npr_mi.fit.config import preset
from npr_mi.field.io import load_field
from npr_mi.pipeline import dataset_hash, dataset_key, ensure_dataset, ensure_fit, fit_key, scene_files

SCENES = Path(__file__).resolve().parents[1] / "scenes"
TINY = DatasetConfig(views=3, test_views=1, res=16, spp=1)
SCENE = """<scene version="3.0.0">
    <default name="mesh" value="ball.obj"/>
    <shape type="obj">
        <string name="filename" value="$mesh"/>
        <transform name="to_world"><scale value="0.8"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.4, 0.3"/></bsdf>
    </shape>
    <include filename="lights.xml"/>
</scene>
"""
LIGHTS = """<scene version="3.0.0">
    <emitter type="directional">
        <vector name="direction" value="-0.4, -1, -0.3"/>
        <rgb name="irradiance" value="3, 3, 3"/>
    </emitter>
    <emitter type="constant"><rgb name="radiance" value="0.3, 0.3, 0.3"/></emitter>
</scene>
"""


def _scene(d: Path) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    shutil.copy(SCENES / "sphere.obj", d / "ball.obj")
    (d / "lights.xml").write_text(LIGHTS)
    (d / "ball.xml").write_text(SCENE)
    return d / "ball.xml"


def _tiny_fit(**kw):
    base = dict(resolutions=(8, 12), iterations=(2, 2), batch_rays=256, light_grid_res=8, shadow_refresh=0)
    base.update(kw)
    return preset("fast", **base)


def test_scene_files_follow_filenames_defaults_and_includes(tmp_path):
    xml = _scene(tmp_path / "s")
    files = scene_files(xml)
    assert files[0] == xml.resolve()
    assert {f.name for f in files} == {"ball.xml", "ball.obj", "lights.xml"}
    assert (SCENES / "spot.obj").resolve() in scene_files(SCENES / "spot.xml")
    (tmp_path / "s" / "ball.obj").unlink()
    with pytest.raises(FileNotFoundError, match="ball.obj"):
        scene_files(xml)
    (tmp_path / "bad.xml").write_text("<scene version='3.0.0'><shape>")
    with pytest.raises(ValueError, match="bad.xml"):
        scene_files(tmp_path / "bad.xml")


def test_dataset_key_changes_with_any_content_but_not_the_location(tmp_path):
    xml = _scene(tmp_path / "a")
    k = dataset_key(xml, TINY)
    assert len(k) == 64 and k == dataset_key(xml, TINY)
    moved = _scene(tmp_path / "elsewhere" / "b")
    assert dataset_key(moved, TINY) == k
    # settings, the XML text, the mesh, the included file: each changes the key
    keys = {k, dataset_key(xml, DatasetConfig(views=3, test_views=1, res=16, spp=1, seed=1)),
            dataset_key(xml, TINY, lines=False)}
    with open(tmp_path / "a" / "ball.obj", "a") as f:
        f.write("# touched\n")
    keys.add(dataset_key(xml, TINY))
    (tmp_path / "a" / "lights.xml").write_text(LIGHTS.replace("0.3, 0.3, 0.3", "0.2, 0.2, 0.2"))
    keys.add(dataset_key(xml, TINY))
    xml.write_text(SCENE.replace("0.6, 0.4, 0.3", "0.5, 0.4, 0.3"))
    keys.add(dataset_key(xml, TINY))
    assert len(keys) == 6
    with pytest.raises(ValueError, match="--res"):
        dataset_key(xml, {"res": 2})
    with pytest.raises(ValueError, match="settings.*resolution"):
        dataset_key(xml, {"resolution": 32})


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A scene, its dataset under out/ and the first ensure_dataset result."""
    root = tmp_path_factory.mktemp("pipe")
    xml = _scene(root / "scene")
    out = root / "out"
    first = ensure_dataset(xml, out, TINY, lines=False)
    return xml, out, first


def test_ensure_dataset_reuses_then_rebuilds_on_change(built):
    xml, out, first = built
    assert not first.reused and first.path == out / "dataset"
    assert load_dataset(first.path, "train", gt=False).images.shape == (3, 16, 16, 4)
    rec = json.loads((out / "dataset.key.json").read_text())
    assert rec["key"] == first.key == dataset_key(xml, TINY, lines=False)
    stamp = (first.path / "meta.json").stat().st_mtime_ns
    again = ensure_dataset(xml, out, TINY, lines=False)
    assert again.reused and again.key == first.key
    assert (first.path / "meta.json").stat().st_mtime_ns == stamp
    # the dataset was replaced behind the cache's back: the stale key does not count
    meta = json.loads((first.path / "meta.json").read_text())
    (first.path / "meta.json").write_text(json.dumps({**meta, "scene": "other"}))
    assert not ensure_dataset(xml, out, TINY, lines=False).reused
    assert ensure_dataset(xml, out, TINY, lines=False).reused


def test_ensure_fit_reuses_refits_on_change_and_resumes(built):
    xml, out, ds = built
    cfg = _tiny_fit()
    f1 = ensure_fit(ds.path, cfg, out)
    assert not f1.reused and f1.path == out / "fit.npz"
    field = load_field(f1.path)
    assert field.sigma.shape == (12, 12, 12) and np.all(np.isfinite(field.sigma))
    assert field.meta["fit_config"]["iterations"] == [2, 2]
    assert f1.key == fit_key(ds.path, cfg)
    stamp = f1.path.stat().st_mtime_ns
    f2 = ensure_fit(ds.path, cfg, out)
    assert f2.reused and f2.path.stat().st_mtime_ns == stamp
    # another preset / config refits
    cfg2 = _tiny_fit(iterations=(2, 3))
    f3 = ensure_fit(ds.path, cfg2, out)
    assert not f3.reused and f3.key != f1.key
    assert load_field(f3.path).meta["fit_config"]["iterations"] == [2, 3]
    assert ensure_fit(ds.path, cfg2, out).reused
    # other dataset content, or another seed, changes the fit key
    copy = out.parent / "copy"
    shutil.copytree(ds.path, copy)
    assert dataset_hash(copy) == dataset_hash(ds.path) and fit_key(copy, cfg2) == f3.key
    (copy / "lights.json").write_text((copy / "lights.json").read_text() + " ")
    assert fit_key(copy, cfg2) != f3.key
    assert fit_key(ds.path, cfg2, seed=1) != f3.key

    # an interrupted fit (stage 0 checkpointed) with the same key resumes from its checkpoint
    cfg3 = _tiny_fit(iterations=(1, 2))
    key3 = fit_key(ds.path, cfg3)
    ck = checkpoint_path(out / "fit.npz")
    fit_field(fit_data(ds.path), cfg3, checkpoint=ck, stop_after_stage=0)
    (ck.parent / (ck.name + ".key")).write_text(key3 + "\n")
    stage0 = json.loads(bytes(np.load(ck)["header"]).decode())["stats"][0]
    f4 = ensure_fit(ds.path, cfg3, out)
    assert not f4.reused and f4.key == key3
    stats = load_field(f4.path).meta["fit_stats"]
    assert len(stats) == 2 and stats[0]["seconds"] == stage0["seconds"]  # stage 0 came from the checkpoint
    assert not ck.exists() and not (ck.parent / (ck.name + ".key")).exists()
    # a checkpoint left by a fit with another key is discarded, not resumed
    # (resuming it would fail: fit_field refuses a checkpoint of another config)
    fit_field(fit_data(ds.path), cfg3, checkpoint=ck, stop_after_stage=0)
    (ck.parent / (ck.name + ".key")).write_text(key3 + "\n")
    stale = json.loads(bytes(np.load(ck)["header"]).decode())["stats"][0]
    f5 = ensure_fit(ds.path, cfg, out)
    assert not f5.reused and f5.key == f1.key
    assert load_field(f5.path).meta["fit_stats"][0]["seconds"] != stale["seconds"]
    assert not ck.exists()


def test_bad_arguments_name_them(built, tmp_path):
    xml, out, ds = built
    with pytest.raises(FileNotFoundError, match="nope.xml"):
        ensure_dataset(tmp_path / "nope.xml", tmp_path / "o", TINY)
    (tmp_path / "o2" / "dataset").mkdir(parents=True)
    (tmp_path / "o2" / "dataset" / "mine.txt").write_text("keep")
    with pytest.raises(ValueError, match="not an npr-mi dataset"):
        ensure_dataset(xml, tmp_path / "o2", TINY, lines=False)
    assert (tmp_path / "o2" / "dataset" / "mine.txt").read_text() == "keep"
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="out_root"):
        ensure_dataset(xml, tmp_path / "file", TINY)
    with pytest.raises(FileNotFoundError, match="dataset_dir"):
        ensure_fit(tmp_path / "none", "fast", tmp_path)
    with pytest.raises(ValueError, match="preset"):
        ensure_fit(ds.path, "slowest", tmp_path)
