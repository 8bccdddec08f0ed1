"""Field files: round trip, atomic writes, clear errors for bad files."""
import dataclasses
import json
import zipfile

import numpy as np
import pytest

from npr_mi.field.grid import Field
from npr_mi.field.io import FORMAT_VERSION, FieldFileError, load_field, save_field


@dataclasses.dataclass
class _Cfg:
    stages: tuple = (32, 64)
    lr: float = 0.01


def _field():
    rng = np.random.default_rng(0)
    f = Field((-1, -1, -0.5), (1, 1.5, 0.5), rng.random((6, 7, 8)).astype(np.float32),
              albedo=rng.random((6, 7, 8, 3)).astype(np.float32),
              roughness=rng.random((6, 7, 8)).astype(np.float32),
              normal=rng.standard_normal((6, 7, 8, 3)).astype(np.float32),
              meta={"fit": _Cfg(), "dataset_hash": "abc123", "iters": np.int64(5)})
    f.update_occupancy(factor=2)
    return f


def test_round_trip(tmp_path):
    f = _field()
    path = save_field(f, tmp_path / "sub" / "fit.npz")
    g = load_field(path)
    for name in ("sigma", "albedo", "roughness", "normal", "occupancy"):
        assert np.array_equal(getattr(g, name), getattr(f, name)), name
    assert g.occupancy.dtype == bool
    assert np.array_equal(g.bbox_min, f.bbox_min) and np.array_equal(g.bbox_max, f.bbox_max)
    assert g.meta == {"fit": {"stages": [32, 64], "lr": 0.01}, "dataset_hash": "abc123", "iters": 5}
    # optional grids stay absent
    h = load_field(save_field(Field((0, 0, 0), (1, 1, 1), np.ones((2, 2, 2))), tmp_path / "b.npz",
                              compress=False))
    assert h.albedo is None and h.roughness is None and h.normal is None and h.occupancy is None


def test_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "fit.npz"
    save_field(_field(), path)
    before = path.read_bytes()

    class Boom(RuntimeError):
        pass

    def fail(*a, **k):
        raise Boom("disk full")

    monkeypatch.setattr(np, "savez_compressed", fail)
    with pytest.raises(Boom):
        save_field(_field(), path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fit.npz"]  # no temp file left


def test_non_dict_meta_and_unserialisable_meta(tmp_path):
    f = _field()
    f.meta = {"x": object()}
    with pytest.raises(ValueError, match="meta"):
        save_field(f, tmp_path / "m.npz")
    assert not (tmp_path / "m.npz").exists()


def _one_line(e):
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_missing_file(tmp_path):
    with pytest.raises(FieldFileError) as e:
        load_field(tmp_path / "nope.npz")
    assert "nope.npz" in _one_line(e)


def test_truncated_file(tmp_path):
    path = save_field(_field(), tmp_path / "fit.npz")
    data = path.read_bytes()
    for cut in (len(data) // 2, 100, 10):
        bad = tmp_path / f"cut{cut}.npz"
        bad.write_bytes(data[:cut])
        with pytest.raises(FieldFileError) as e:
            load_field(bad)
        assert f"cut{cut}.npz" in _one_line(e)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"\x00" * 300)
    with pytest.raises(ValueError, match="garbage.npz"):
        load_field(garbage)


def test_other_version_and_non_field_npz(tmp_path):
    path = save_field(_field(), tmp_path / "fit.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["version"] = np.array(FORMAT_VERSION + 1)
    np.savez(tmp_path / "v2.npz", **arrays)
    with pytest.raises(FieldFileError) as e:
        load_field(tmp_path / "v2.npz")
    msg = _one_line(e)
    assert "v2.npz" in msg and f"version {FORMAT_VERSION + 1}" in msg
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(FieldFileError, match="other.npz.*not an npr-mi field"):
        load_field(tmp_path / "other.npz")
    arrays["version"] = np.array(FORMAT_VERSION)
    arrays["albedo"] = np.zeros((2, 2, 2, 2), np.float32)
    np.savez(tmp_path / "badshape.npz", **arrays)
    with pytest.raises(FieldFileError, match="badshape.npz.*albedo"):
        load_field(tmp_path / "badshape.npz")
    arrays.pop("albedo")
    arrays["meta"] = np.array(json.dumps([1, 2]))
    np.savez(tmp_path / "badmeta.npz", **arrays)
    with pytest.raises(FieldFileError, match="badmeta.npz.*meta"):
        load_field(tmp_path / "badmeta.npz")


def test_zip_member_corruption(tmp_path):
    path = save_field(_field(), tmp_path / "fit.npz", compress=False)
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("sigma.npy")
    start = info.header_offset + 30 + len(info.filename) + 200
    data[start:start + 50] = b"\xff" * 50  # corrupt the payload: CRC mismatch on read
    bad = tmp_path / "crc.npz"
    bad.write_bytes(bytes(data))
    with pytest.raises(FieldFileError, match="crc.npz"):
        load_field(bad)
