"""Videos: npr_mi.video round trips, `npr-mi render --video`, and orbits on the dataset's test-orbit path."""
import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from npr_mi import cli
from npr_mi.data.dataset import DatasetConfig, load_dataset, make_dataset
from npr_mi.field.io import save_field
from npr_mi.field.voxelize import field_from_sdf, sphere_sdf
from npr_mi.stylize import dataset_orbit, render_fit
from npr_mi.video import check_video_path, read_video, write_video

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def _frames(n=4, h=24, w=32):
    """Distinct frames: a bright square moving right over a grey ramp."""
    out = []
    for i in range(n):
        x = np.tile(np.linspace(30, 120, w, dtype=np.float64)[None, :, None], (h, 1, 3))
        x[4:12, 4 + 5 * i:12 + 5 * i] = (250, 40, 40)
        out.append(x.astype(np.uint8))
    return out


@pytest.mark.parametrize("ext", [".mp4", ".gif"])
def test_video_decodes_to_the_frames(tmp_path, ext):
    frames = _frames()
    p = write_video(tmp_path / f"orbit{ext}", frames, fps=8)
    assert p == tmp_path / f"orbit{ext}" and p.stat().st_size > 0
    back = read_video(p)
    assert back.shape == (4, 24, 32, 3) and back.dtype == np.uint8
    tol = 12 if ext == ".mp4" else 3  # lossy H.264 / 256-colour palette
    for a, b in zip(frames, back):
        assert np.mean(np.abs(a.astype(int) - b.astype(int))) < tol
    # the moving square is where it should be in every frame (frame order kept)
    for i, b in enumerate(back):
        assert b[8, 8 + 5 * i, 0] > 180 and b[8, 8 + 5 * i, 1] < 110
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".")]  # no temp file left


def test_float_frames_are_srgb_encoded_and_odd_sizes_padded(tmp_path):
    lin = np.full((15, 21, 3), 0.2140, np.float32)  # linear 0.214 = sRGB 0.5
    back = read_video(write_video(tmp_path / "grey.gif", [lin, lin * 0 + 1.0]))
    assert back.shape == (2, 15, 21, 3)
    assert abs(int(back[0, 5, 5, 0]) - 128) <= 2 and back[1, 5, 5, 0] == 255
    mp4 = read_video(write_video(tmp_path / "odd.mp4", [lin, lin]))
    assert mp4.shape == (2, 16, 22, 3)  # H.264 4:2:0 needs even sizes: padded by one row/column
    assert abs(int(mp4[0, 8, 10, 0]) - 128) <= 6


def test_bad_input_is_a_one_line_error_and_writes_nothing(tmp_path):
    with pytest.raises(ValueError, match=r"out\.avi.*\.mp4 or \.gif") as e:
        write_video(tmp_path / "out.avi", _frames(1))
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match=r"frames\[1\]: size 16x8"):
        write_video(tmp_path / "a.mp4", [_frames(1)[0], np.zeros((8, 16, 3), np.uint8)])
    with pytest.raises(ValueError, match="frames: no frames"):
        write_video(tmp_path / "b.gif", [])
    with pytest.raises(ValueError, match="fps"):
        write_video(tmp_path / "c.gif", _frames(1), fps=0)
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match=r"frames\[0\]: .*junk\.png"):
        write_video(tmp_path / "d.gif", [tmp_path / "junk.png"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["junk.png"]
    assert check_video_path("x.GIF") == Path("x.GIF")


@pytest.fixture(scope="module")
def sphere_fit(tmp_path_factory):
    d = tmp_path_factory.mktemp("fit")
    f = field_from_sdf(sphere_sdf(radius=0.6), res=16, albedo=(0.7, 0.5, 0.3), sigma_max=200.0)
    return save_field(f, d / "fit.npz")


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    d = tmp_path_factory.mktemp("ds") / "ds"
    cfg = DatasetConfig(views=1, test_views=3, res=16, spp=1, elevation_deg=35.0, radius=4.0)
    return make_dataset(SCENES / "spot.xml", d, cfg, lines=False)


@pytest.mark.parametrize("ext", [".mp4", ".gif"])
def test_render_verb_writes_the_orbit_video(tmp_path, capsys, sphere_fit, ext):
    out, video = tmp_path / "views", tmp_path / f"orbit{ext}"
    rc = cli.main(["--quiet", "render", str(sphere_fit), "--style", "gooch", "--views", "orbit:3",
                   "--res", "16", "--out", str(out), "--video", str(video), "--fps", "6"])
    assert rc == 0, capsys.readouterr().err
    back = read_video(video)
    assert back.shape == (3, 16, 16, 3)
    pngs = sorted(out.glob("gooch_*.png"))
    assert len(pngs) == 3
    for png, frame in zip(pngs, back):
        ref = iio.imread(png)[..., :3].astype(int)
        assert np.mean(np.abs(ref - frame.astype(int))) < 10
    info = json.loads((out / "render.json").read_text())
    assert info["video"] == str(video) and info["fps"] == 6.0


def test_render_verb_rejects_a_bad_video_name_before_rendering(tmp_path, capsys, sphere_fit):
    out = tmp_path / "views"
    rc = cli.main(["--quiet", "render", str(sphere_fit), "--views", "orbit:2", "--res", "16",
                   "--out", str(out), "--video", str(tmp_path / "orbit.avi")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "--video" in err and "orbit.avi" in err
    assert not out.exists()
    rc = cli.main(["--quiet", "render", str(sphere_fit), "--out", str(out), "--video",
                   str(tmp_path / "o.gif"), "--fps", "-1"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--fps" in err and not out.exists()


def test_orbit_follows_the_datasets_test_orbit(tmp_path, tiny_dataset, sphere_fit):
    test = load_dataset(tiny_dataset, "test", gt=False).cameras
    cams = dataset_orbit(tiny_dataset, 3)
    assert len(cams) == 3
    for a, b in zip(cams, test):
        np.testing.assert_allclose(a.c2w, b.c2w, atol=1e-9)
        assert (a.width, a.height) == (16, 16) and a.fov_x == pytest.approx(b.fov_x)
    # more frames on the same path, at another size: same circle, same start, same elevation
    six = dataset_orbit(tiny_dataset, 6, res=24)
    np.testing.assert_allclose(six[0].c2w, test[0].c2w, atol=1e-9)
    np.testing.assert_allclose(six[2].c2w, test[1].c2w, atol=1e-9)
    assert six[0].width == 24
    # the render verb's orbit:N with a dataset draws exactly the test views (and its video)
    render_fit(sphere_fit, "normal", tmp_path / "orbit", views="orbit:3", dataset=tiny_dataset,
               video=tmp_path / "o.gif")
    render_fit(sphere_fit, "normal", tmp_path / "test", views="test", dataset=tiny_dataset)
    for i in range(3):
        np.testing.assert_array_equal(iio.imread(tmp_path / "orbit" / f"normal_{i:03d}.png"),
                                      iio.imread(tmp_path / "test" / f"normal_{i:03d}.png"))
    assert read_video(tmp_path / "o.gif").shape[0] == 3
    # a plain NeRF folder (no npr-mi settings) has no orbit to follow
    assert dataset_orbit(tmp_path, 3) is None
