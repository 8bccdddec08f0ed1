"""Property tests of every reader: arbitrary JSON values and bytes give a result or one error line.

Readers: the transforms files of the three layouts (NeRF-synthetic
``transforms_<split>.json``, nerfstudio ``transforms.json``, TensoIR
``metadata.json``), ``lights.json``, ``meta.json`` and fit files
(:func:`npr_mi.field.io.load_field`).  Each either returns its result or
raises its one error type (:class:`DatasetError` / :class:`FieldFileError`,
both ``ValueError``) with a one-line message naming the file — never another
exception, a traceback or a silently wrong dataset.
"""
import io
import json
import math
import shutil
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from npr_mi.data import DatasetError, load_dataset, look_at
from npr_mi.data.lights import read_lights

SETTINGS = settings(max_examples=60, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

json_scalars = (st.none() | st.booleans() | st.integers(-10 ** 20, 10 ** 20)
                | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12))
json_values = st.recursive(json_scalars, lambda c: st.lists(c, max_size=5)
                           | st.dictionaries(st.text(max_size=8), c, max_size=5), max_leaves=25)
# values shaped like the real thing, so the checks deep inside the readers are reached
numbers = st.floats(-10, 10) | st.integers(-3, 3) | st.sampled_from([0.0, math.nan, math.inf, 1e308])
matrices = (st.lists(st.lists(numbers, min_size=4, max_size=4), min_size=3, max_size=4)
            | st.lists(numbers, min_size=16, max_size=16) | json_values)
near_values = json_values | numbers | matrices | st.sampled_from(
    ["./train/r_0", "../x", "/etc/passwd", "", "r_1.png", "OPENCV", "OPENCV_FISHEYE", "train/r_0\x00"])


def _write_views(folder: Path, names, size=8):
    rng = np.random.default_rng(0)
    for name in names:
        p = folder / name
        p.parent.mkdir(parents=True, exist_ok=True)
        img = rng.integers(0, 256, (size, size, 4), dtype=np.uint8)
        img[..., 3] = np.where(np.arange(size)[:, None] < size // 2, 255, 0)
        iio.imwrite(p, img)


def _pose(i):
    return look_at([3.0 * math.cos(i), 0.5, 3.0 * math.sin(i)], [0, 0, 0])


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    base = tmp_path_factory.mktemp("readers")
    nerf = base / "nerf"
    _write_views(nerf, ["train/r_0.png", "train/r_1.png"])
    nerf_tf = {"camera_angle_x": 0.8, "frames": [
        {"file_path": f"./train/r_{i}", "transform_matrix": _pose(i).tolist()} for i in range(2)]}
    (nerf / "transforms_train.json").write_text(json.dumps(nerf_tf))
    ns = base / "ns"
    _write_views(ns, ["images/a.png", "images/b.png", "images/c.png"])
    ns_tf = {"fl_x": 9.0, "fl_y": 8.0, "cx": 4.2, "cy": 3.9, "w": 8, "h": 8, "camera_model": "OPENCV",
             "k1": 0.0, "frames": [{"file_path": f"images/{c}.png", "transform_matrix": _pose(i).tolist()}
                                   for i, c in enumerate("abc")]}
    (ns / "transforms.json").write_text(json.dumps(ns_tf))
    ti = base / "tensoir"
    _write_views(ti, ["train_000/rgba.png", "train_000/albedo.png", "train_000/normal.png"])
    ti_md = {"imw": 8, "imh": 8, "cam_angle_x": 0.8, "cam_transform_mat": ",".join(map(str, _pose(0).ravel()))}
    (ti / "train_000" / "metadata.json").write_text(json.dumps(ti_md))
    return {"nerf": (nerf, "transforms_train.json", nerf_tf, "train"),
            "ns": (ns, "transforms.json", ns_tf, "all"),
            "tensoir": (ti, "train_000/metadata.json", ti_md, "train")}


def _check_load(root: Path, split: str):
    try:
        ds = load_dataset(root, split)
    except DatasetError as e:
        msg = str(e)
        assert msg and "\n" not in msg, msg
        return None
    assert len(ds.cameras) == ds.images.shape[0] >= 1
    assert np.all(np.isfinite(ds.images))
    for c in ds.cameras:
        assert np.all(np.isfinite(c.c2w)) and np.all(np.isfinite(c.K))
        r = c.c2w[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=3e-3)
    return ds


def _mutate(doc, path, value):
    """``doc`` with the entry at ``path`` (keys / indices) replaced by ``value``."""
    doc = json.loads(json.dumps(doc))
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return doc


def _paths(doc, prefix=()):
    out = [prefix] if prefix else []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, prefix + (i,))
    return out


@pytest.mark.parametrize("layout", ["nerf", "ns", "tensoir"])
def test_transforms_files_arbitrary_json_or_bytes(folders, layout):
    root, name, _, split = folders[layout]
    target = root / name
    good = target.read_bytes()

    @SETTINGS
    @given(st.one_of(json_values.map(lambda v: json.dumps(v).encode()), st.binary(max_size=200)))
    def run(content):
        target.write_bytes(content)
        _check_load(root, split)

    try:
        run()
    finally:
        target.write_bytes(good)
    assert _check_load(root, split) is not None      # the untouched file loads


@pytest.mark.parametrize("layout", ["nerf", "ns", "tensoir"])
def test_transforms_files_one_entry_replaced(folders, layout):
    root, name, doc, split = folders[layout]
    target = root / name
    good = target.read_bytes()
    paths = _paths(doc)

    @SETTINGS
    @given(st.sampled_from(paths), near_values)
    def run(path, value):
        target.write_text(json.dumps(_mutate(doc, path, value)))
        _check_load(root, split)

    try:
        run()
    finally:
        target.write_bytes(good)


@pytest.mark.parametrize("which", ["lights.json", "meta.json"])
def test_lights_and_meta_arbitrary_json_or_bytes(folders, which):
    root, _, _, split = folders["nerf"]
    target = root / which
    shapes = st.lists(st.fixed_dictionaries(
        {"type": st.sampled_from(["point", "directional", "constant", "envmap", "spot", "area", "other"])},
        optional={k: near_values for k in ("position", "direction", "intensity", "irradiance", "radiance",
                                           "filename", "scale", "to_world", "shape")}), max_size=3)
    metas = st.fixed_dictionaries({}, optional={"bbox": matrices, "all_diffuse": near_values,
                                                "scene": near_values})

    @SETTINGS
    @given(st.one_of(json_values.map(lambda v: json.dumps(v).encode()), st.binary(max_size=200),
                     (shapes if which == "lights.json" else metas).map(lambda v: json.dumps(v).encode())))
    def run(content):
        target.write_bytes(content)
        ds = _check_load(root, split)
        if which == "lights.json":
            try:
                lights = read_lights(target)
            except ValueError as e:
                assert "\n" not in str(e) and str(target) in str(e)
            else:
                assert isinstance(lights, list) and ds is not None and ds.lights == lights
        elif ds is not None:
            assert ds.bbox_hint is None or (ds.bbox_hint.shape == (2, 3) and np.all(np.isfinite(ds.bbox_hint)))

    try:
        run()
    finally:
        target.unlink(missing_ok=True)


# ---------------------------------------------------------------- fit files ---
def _npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


arrays = st.one_of(
    st.builds(lambda s, v: np.full(s, v, np.float32), st.lists(st.integers(0, 4), max_size=4).map(tuple),
              st.floats(allow_nan=True, allow_infinity=True, width=32)),
    st.builds(lambda n: np.arange(n, dtype=np.int64), st.integers(0, 5)),
    st.text(max_size=10).map(np.asarray), st.just(np.zeros((2, 2, 2), np.float16)),
    st.just(np.zeros((2, 2, 2), bool)),
    st.just(np.full((3, 3, 3, 3), "x")), st.just(np.zeros((2, 2, 2, 1), [("a", "f4")])))


def test_fit_files_arbitrary_bytes_or_arrays(tmp_path):
    from npr_mi.field.io import FORMAT, FORMAT_VERSION, FieldFileError, load_field

    target = tmp_path / "f.npz"
    good = {"format": np.asarray(FORMAT), "version": np.asarray(FORMAT_VERSION),
            "bbox_min": -np.ones(3), "bbox_max": np.ones(3), "sigma": np.ones((4, 4, 4, 1), np.float32),
            "meta": np.asarray("{}")}
    keys = st.sampled_from(["bbox_min", "bbox_max", "sigma", "albedo", "roughness", "normal", "occupancy",
                            "version", "format"])
    metas = st.one_of(json_values.map(json.dumps), st.text(max_size=30),
                      st.sampled_from([3, 200, 5000, 100000]).map(lambda d: "[" * d + "]" * d))

    @SETTINGS
    @given(st.one_of(
        st.binary(max_size=300),
        st.builds(lambda k, a: _npz_bytes({**good, k: a}), keys, arrays),
        st.builds(lambda m: _npz_bytes({**good, "meta": np.asarray(m)}), metas),
        st.builds(lambda b, cut: b[:cut], st.just(_npz_bytes(good)), st.integers(0, 2000))))
    def run(content):
        target.write_bytes(content)
        try:
            f = load_field(target)
        except FieldFileError as e:
            assert "\n" not in str(e) and str(target) in str(e), str(e)
        else:
            assert np.all(np.isfinite(f.sigma))

    run()
    shutil.rmtree(tmp_path, ignore_errors=True)
