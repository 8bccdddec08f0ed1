"""The render pipeline (npr_mi.stylize) on synthetic AOVs, and the `npr-mi render` argument checks."""
import json

import imageio.v3 as iio
import numpy as np
import pytest

from npr_mi import cli
from npr_mi.data.cameras import Camera, look_at
from npr_mi.data.exr import read_exr
from npr_mi.stylize import (RAW_STYLES, STYLES, aov_picture, needed_aovs, parse_background, parse_views,
                           render_views, style_params)
from npr_mi.shading import GOOCH_PAPER, analytic_sphere_aovs, shade_aovs, to_uint8

CAMS = [Camera(look_at((4.0 * np.sin(a), 1.0, 4.0 * np.cos(a))), 32, 24, np.radians(45)) for a in (0.0, 1.5)]


def sphere_aov_fn(calls):
    def fn(cam, names):
        calls.append(tuple(names))
        a = analytic_sphere_aovs(cam, radius=1.0, albedo=(0.6, 0.4, 0.9), roughness=0.3)
        return {k: a[k] for k in names}
    return fn


@pytest.mark.parametrize("style", ["blinn_phong", "specular", "gooch", "toon"])
def test_shaded_styles_write_the_shaded_pngs(tmp_path, style):
    calls = []
    params = GOOCH_PAPER if style == "gooch" else None
    files = render_views(sphere_aov_fn(calls), CAMS, style, tmp_path, light="point:2,3,4",
                         background=(0.1, 0.2, 0.3), params=params)
    pngs = sorted(tmp_path.glob("*.png"))
    assert [p.name for p in pngs] == [f"{style}_000.png", f"{style}_001.png"]
    assert set(files) == set(pngs) | {tmp_path / "render.json"}
    for cam, p in zip(CAMS, pngs):
        a = analytic_sphere_aovs(cam, radius=1.0, albedo=(0.6, 0.4, 0.9), roughness=0.3)
        ref = to_uint8(shade_aovs(a, params or style, "point:2,3,4", cam, (0.1, 0.2, 0.3)))
        np.testing.assert_array_equal(iio.imread(p), ref)
    # only the AOVs the style needs were asked for
    need = set(calls[0])
    assert {"normal", "opacity", "depth"} <= need and (("albedo" in need) == (style != "specular"))
    info = json.loads((tmp_path / "render.json").read_text())
    assert info["style"] == style and info["light"] == "point:2,3,4" and info["params"]["style"] == style


@pytest.mark.parametrize("style", RAW_STYLES)
def test_raw_styles_write_exr_and_png(tmp_path, style):
    calls = []
    render_views(sphere_aov_fn(calls), CAMS[:1], style, tmp_path)
    assert calls == [(style, "opacity")]
    layers = read_exr(tmp_path / f"{style}_000.exr")
    a = analytic_sphere_aovs(CAMS[0], radius=1.0, albedo=(0.6, 0.4, 0.9), roughness=0.3)
    raw = np.asarray(next(v for k, v in layers.items() if k.startswith(style)), np.float32)
    np.testing.assert_allclose(raw.reshape(a[style].shape), a[style], atol=1e-6)
    png = iio.imread(tmp_path / f"{style}_000.png")
    assert png.shape == (24, 32, 3)
    m = a["opacity"] > 0
    assert np.all(png[~m] == 255)  # white background
    pic = aov_picture(a, style)
    if style == "normal":
        np.testing.assert_allclose(pic[m], 0.5 * (a["normal"][m] + 1), atol=1e-6)
    if style == "depth":
        assert np.isclose(pic[m].min(), 0.0) and np.isclose(pic[m].max(), 1.0)


def test_soft_opacity_blends_over_background():
    a = analytic_sphere_aovs(CAMS[0], radius=1.0)
    a["opacity"] = a["opacity"] * 0.5
    pic = aov_picture(a, "albedo", background=(0, 0, 1))
    m = a["opacity"] > 0
    np.testing.assert_allclose(pic[m][:, 2], 0.5 * a["albedo"][m][:, 2] + 0.5, atol=1e-6)


def test_argument_parsing():
    assert parse_views("test") == ("test", None) and parse_views("orbit:12") == ("orbit", 12)
    for bad in ("orbit:0", "orbit:x", "spiral:3", "orbit"):
        with pytest.raises(ValueError, match="^views"):
            parse_views(bad)
    assert parse_background("0.5") == (0.5, 0.5, 0.5) and parse_background("0,0.5,1") == (0, 0.5, 1)
    with pytest.raises(ValueError, match="^background"):
        parse_background("1,2")
    assert style_params("gooch", {"preset": "paper"}) == GOOCH_PAPER
    p = style_params("toon", {"thresholds": "0,0.5", "levels": "0.1,0.5,1", "rim": "0.3"})
    assert p.thresholds == (0.0, 0.5) and p.rim == 0.3
    with pytest.raises(ValueError, match="param shinyness"):
        style_params("blinn_phong", {"shinyness": "3"})
    with pytest.raises(ValueError, match="param shininess: must be >= 0"):
        style_params("blinn_phong", {"shininess": "-3"})
    with pytest.raises(ValueError, match="param thresholds: must be strictly increasing"):
        style_params("toon", {"thresholds": "0.5,0.1", "levels": "0.1,0.5,1"})
    assert needed_aovs("gooch", "dir:0,-1,0", has_roughness=False) == ("normal", "opacity", "albedo")
    assert tuple(cli.RENDER_STYLES) == STYLES


def _run_cli(argv, capsys):
    code = cli.main(argv)
    return code, capsys.readouterr().err


def test_cli_errors_name_the_argument(tmp_path, capsys):
    fit = tmp_path / "fit.npz"
    code, err = _run_cli(["render", str(fit), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "FIT" in err and "no such file" in err
    fit.write_bytes(b"not a field")
    for extra, name in ((["--light", "spot:1,2,3"], "--light"), (["--views", "orbit:0"], "--views"),
                        (["--background", "1,x,1"], "--background"), (["--param", "shininess"], "--param"),
                        (["--param", "shininess=-1", "--style", "blinn_phong"], "--param"),
                        (["--param", "rim=1", "--style", "depth"], "--param")):
        code, err = _run_cli(["render", str(fit), "--out", str(tmp_path / "o")] + extra, capsys)
        assert code == 2 and name in err, (extra, err)
        assert len(err.strip().splitlines()) == 1
    code, err = _run_cli(["render", str(fit), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "fit.npz" in err  # a corrupt field file is named
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
