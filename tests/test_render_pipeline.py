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
from npr_mi.shading import GOOCH_PAPER, SpecularParams, analytic_sphere_aovs
from npr_mi.shading.formulas import style_of

CAMS = [Camera(look_at((4.0 * np.sin(a), 1.0, 4.0 * np.cos(a))), 32, 24, np.radians(45)) for a in (0.0, 1.5)]


def sphere_aov_fn(calls):
    def fn(cam, names):
        calls.append(tuple(names))
        a = analytic_sphere_aovs(cam, radius=1.0, albedo=(0.6, 0.4, 0.9), roughness=0.3)
        return {k: a[k] for k in names}
    return fn


def srgb8(x):
    """IEC 61966-2-1 sRGB encoding to 8 bits, written out here as the reference."""
    x = np.clip(np.asarray(x, np.float64), 0.0, 1.0)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    return np.round(255.0 * y).astype(int)


def _unit(a):
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def sphere_geometry(cam, radius=1.0):
    """Hit mask, unit normal N, unit direction to the eye V and point P of a sphere at the origin."""
    o, d = cam.rays()
    b = np.sum(o * d, -1)
    disc = b * b - (np.sum(o * o, -1) - radius ** 2)
    hit = disc >= 0
    t = -b - np.sqrt(np.maximum(disc, 0))
    p = o + t[..., None] * d
    return hit, p / radius, -d, p


KD = np.array([0.6, 0.4, 0.9])
BG = np.array([0.1, 0.2, 0.3])


def hand_shaded(style, cam):
    """The four styles at their defaults (Gooch: the paper preset) for the light at (2, 3, 4), in numpy.

    The literal numbers are the published defaults: Blinn-Phong k_a = 0.1, k_s = 0.5, α = 32;
    specular k_s = 1, α = 32; Gooch b = 0.5, y = 0.25, α = 0.25, β = 0.55; toon one threshold
    at L·N = 0.4 with levels 0.1 and 1.  Roughness 0.3 scales the highlights by 0.7.
    """
    hit, n, v, p = sphere_geometry(cam)
    l = _unit(np.array([2.0, 3.0, 4.0]) - p)
    h = _unit(l + v)
    ndl = np.sum(n * l, -1)[..., None]
    ndh = np.clip(np.sum(n * h, -1), 0, 1)[..., None]
    if style == "blinn_phong":
        c = KD * (0.1 + np.maximum(ndl, 0)) + 0.5 * ndh ** 32 * 0.7
    elif style == "specular":
        c = np.repeat(ndh ** 32 * 0.7, 3, -1)
    elif style == "gooch":
        t = (1 + ndl) / 2
        c = t * (np.array([0.25, 0.25, 0.0]) + 0.55 * KD) + (1 - t) * (np.array([0.0, 0.0, 0.5]) + 0.25 * KD)
    else:
        c = KD * np.where(ndl >= 0.4, 1.0, 0.1)
    img = np.where(hit[..., None], c, BG)
    near_band = hit & (np.abs(ndl[..., 0] - 0.4) < 1e-4) if style == "toon" else np.zeros_like(hit)
    return img, hit, near_band


@pytest.mark.parametrize("style", ["blinn_phong", "specular", "gooch", "toon"])
def test_shaded_styles_write_the_hand_computed_pngs(tmp_path, style):
    calls = []
    params = GOOCH_PAPER if style == "gooch" else None
    files = render_views(sphere_aov_fn(calls), CAMS, style, tmp_path, light="point:2,3,4",
                         background=tuple(BG), params=params)
    pngs = sorted(tmp_path.glob("*.png"))
    assert [p.name for p in pngs] == [f"{style}_000.png", f"{style}_001.png"]
    assert set(files) == set(pngs) | {tmp_path / "render.json"}
    for cam, p in zip(CAMS, pngs):
        ref, hit, skip = hand_shaded(style, cam)
        png = iio.imread(p).astype(int)
        assert png.shape == (24, 32, 3)
        assert 100 < hit.sum() < hit.size - 100
        # one 8-bit step for float32 rounding; toon pixels within 1e-4 of a band edge may go either way
        diff = np.abs(png - srgb8(ref)).max(-1)
        assert diff[~skip].max() <= 1, (style, diff.max())
        assert np.all(png[~hit] == srgb8(BG))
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
    hit, n, v, p = sphere_geometry(CAMS[0])
    exact = {"albedo": np.where(hit[..., None], KD, 0), "normal": np.where(hit[..., None], n, 0),
             "depth": np.where(hit, np.linalg.norm(p - CAMS[0].origin, axis=-1), 0),
             "roughness": np.where(hit, 0.3, 0)}[style]
    raw = np.asarray(next(v for k, v in layers.items() if k.startswith(style)), np.float32)
    np.testing.assert_allclose(raw.reshape(exact.shape), exact, atol=2e-6)
    png = iio.imread(tmp_path / f"{style}_000.png").astype(int)
    assert png.shape == (24, 32, 3)
    assert np.all(png[~hit] == 255)  # white background
    if style == "albedo":  # colour: sRGB-encoded
        assert np.all(png[hit] == srgb8(KD))
    elif style == "normal":  # data: (n + 1)/2 without a transfer curve
        assert np.abs(png[hit] - np.round(255 * (n[hit] + 1) / 2)).max() <= 1
    elif style == "roughness":
        assert np.abs(png[hit] - 255 * 0.3).max() <= 0.5  # 76.5: either neighbour
    else:  # depth: nearest covered pixel black, farthest white, linear between
        d = exact[hit]
        ref = np.round(255 * (d - d.min()) / (d.max() - d.min()))
        assert np.abs(png[hit][:, 0] - ref).max() <= 1 and png[hit].min() == 0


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
    # a style is resolved once into its typed parameters; below that the object itself is passed on
    assert style_of(GOOCH_PAPER) is GOOCH_PAPER and style_of("specular_only") == SpecularParams()
    assert needed_aovs(SpecularParams(), "point:0,0,1") == ("normal", "opacity", "depth", "roughness")
    with pytest.raises(ValueError, match="does not belong to style 'toon'"):
        render_views(sphere_aov_fn([]), CAMS[:1], "toon", "/nonexistent", params=GOOCH_PAPER)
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
