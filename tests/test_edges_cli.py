"""`npr-mi render --edges/--creases/--line-weight/--line-style` and the `lines` style."""
import numpy as np
import pytest

from npr_mi.cli import main
from npr_mi.field.io import save_field
from npr_mi.field.voxelize import field_from_sdf, sphere_sdf


@pytest.fixture(scope="module")
def fit(tmp_path_factory):
    p = tmp_path_factory.mktemp("fit") / "sphere.npz"
    f = field_from_sdf(sphere_sdf(radius=0.6), res=32, sigma_max=100.0, shell=0.01)
    save_field(f, p)
    return p


def _png(path):
    import imageio.v3 as iio

    return np.asarray(iio.imread(path), dtype=np.float32) / 255.0


def test_lines_style_draws_the_outline(fit, tmp_path):
    out = tmp_path / "lines"
    rc = main(["--quiet", "render", str(fit), "--style", "lines", "--edges", "scan-opacity", "--views",
               "orbit:2", "--res", "40", "--line-weight", "1.5,1", "--out", str(out)])
    assert rc == 0
    img = _png(out / "lines_000.png")[..., :3]
    dark = img.mean(-1) < 0.5
    assert 30 < dark.sum() < 400          # a thin ring on white paper
    assert img[0, 0].min() > 0.99 and img[20, 20].min() > 0.99  # background and inside stay white
    import json

    info = json.loads((out / "render.json").read_text())
    assert info["lines"]["edges"] == "scan-opacity" and info["lines"]["line_weight"] == [1.5, 1.0]


def test_gooch_with_sobel_lines(fit, tmp_path):
    plain, lined = tmp_path / "plain", tmp_path / "lined"
    common = ["--quiet", "render", str(fit), "--style", "gooch", "--views", "orbit:1", "--res", "40"]
    assert main(common + ["--out", str(plain)]) == 0
    assert main(common + ["--edges", "sobel", "--creases", "sobel", "--line-style", "manhattan",
                          "--out", str(lined)]) == 0
    a, b = _png(plain / "gooch_000.png")[..., :3], _png(lined / "gooch_000.png")[..., :3]
    changed = np.abs(a - b).max(-1) > 0.05
    assert changed.sum() > 20
    assert b[changed].mean() < a[changed].mean()  # dark silhouettes


@pytest.mark.parametrize("argv,msg", [
    (["--edges", "hed"], "--edges"),
    (["--line-weight", "thick"], "--line-weight"),
    (["--line-weight", "1,-2"], "--line-weight"),
    (["--style", "depth", "--edges", "sobel"], "--edges"),
])
def test_bad_line_arguments(fit, tmp_path, capsys, argv, msg):
    with pytest.raises(SystemExit) if "hed" in argv else _nothing():
        rc = main(["render", str(fit), "--out", str(tmp_path / "o")] + argv)
        assert rc == 2
    assert msg in capsys.readouterr().err


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False
