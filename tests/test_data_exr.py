"""Multi-layer EXR files: round trip, channel names, bad files."""
import numpy as np
import OpenEXR
import pytest

from npr_mi.data.exr import read_exr, write_exr


def test_round_trip_keeps_layers_and_values(tmp_path):
    rng = np.random.default_rng(1)
    layers = {
        "albedo": rng.random((5, 7, 3), dtype=np.float32),
        "normal": rng.standard_normal((5, 7, 3)).astype(np.float32),
        "depth": rng.random((5, 7), dtype=np.float32) * 10,
        "rgba": rng.random((5, 7, 4), dtype=np.float32),
        "feature": rng.random((5, 7, 2), dtype=np.float32),
        "mask": (rng.random((5, 7)) > 0.5),
    }
    p = write_exr(tmp_path / "gt.exr", layers)
    back = read_exr(p)
    assert set(back) == set(layers)
    for k, v in layers.items():
        np.testing.assert_array_equal(back[k], np.asarray(v, dtype=np.float32), err_msg=k)
        assert back[k].dtype == np.float32


def test_channel_names_follow_aov_convention(tmp_path):
    z = np.zeros((2, 3), np.float32)
    rgb = np.zeros((2, 3, 3))
    write_exr(tmp_path / "a.exr", {"albedo": rgb, "normal": rgb, "depth": z, "": rgb})
    with OpenEXR.File(str(tmp_path / "a.exr"), separate_channels=True) as f:
        names = set(f.channels())
    assert names == {"albedo.R", "albedo.G", "albedo.B", "normal.X", "normal.Y", "normal.Z", "depth.Y", "R", "G", "B"}


def test_half_precision_is_close(tmp_path):
    x = np.linspace(0, 4, 12, dtype=np.float32).reshape(3, 4)
    write_exr(tmp_path / "h.exr", {"depth": x}, half=True)
    np.testing.assert_allclose(read_exr(tmp_path / "h.exr")["depth"], x, rtol=1e-3)


def test_mismatched_layer_sizes_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="layers\\['b'\\]"):
        write_exr(tmp_path / "x.exr", {"a": np.zeros((2, 2)), "b": np.zeros((3, 2))})
    assert not list(tmp_path.iterdir())


def test_corrupt_and_missing_files_name_the_file(tmp_path):
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"not an exr at all")
    with pytest.raises(ValueError, match="bad.exr"):
        read_exr(bad)
    with pytest.raises(FileNotFoundError, match="none.exr"):
        read_exr(tmp_path / "none.exr")
