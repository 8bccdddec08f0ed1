"""Rendering a field (voxelised analytic sphere): the npr integrator's field mode and `npr-mi render`."""
import imageio.v3 as iio
import mitsuba as mi
import numpy as np
import pytest

from npr_mi import cli
from npr_mi.data.cameras import Camera, look_at
from npr_mi.field.io import load_field, save_field
from npr_mi.stylize import orbit_views
from npr_mi.field.voxelize import field_from_sdf, sphere_sdf

CAM = Camera(look_at((0.5, 0.8, 4.0)), 32, 32, np.radians(45))
ALBEDO = (0.8, 0.3, 0.2)
R = 0.8


@pytest.fixture(scope="module")
def fit_file(tmp_path_factory):
    f = field_from_sdf(sphere_sdf(radius=R), res=32, albedo=ALBEDO, roughness=0.2)
    path = tmp_path_factory.mktemp("field") / "sphere.npz"
    save_field(f, path)
    return f, path


def srgb8(x):
    """IEC 61966-2-1 sRGB encoding to 8 bits, written out here as the reference."""
    x = np.clip(np.asarray(x, np.float64), 0.0, 1.0)
    return np.round(255 * np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)).astype(int)


#: Largest 8-bit difference of the toon render from the exact sphere's away from band edges (measured: 1).
TOON_MAX_ERR_8BIT = 2


def _sphere_rays(cam, radius=R):
    """Distance of each pixel-centre ray from the sphere's centre, and the exact unit normal where it hits."""
    o, d = cam.rays()
    b = np.sum(o * d, -1)
    dist = np.sqrt(np.maximum(np.sum(o * o, -1) - b * b, 0.0))
    t = -b - np.sqrt(np.maximum(radius ** 2 - dist ** 2, 0.0))
    n = (o + t[..., None] * d) / radius
    pixel = 2 * np.tan(cam.fov_x / 2) / cam.width * np.linalg.norm(cam.origin)  # at the centre's distance
    return dist, n, -d, pixel


def test_npr_integrator_field_mode_renders_the_gooch_sphere(fit_file):
    _, path = fit_file
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "npr", "field": str(path), "light": "dir:-1,-1,-1",
                       "style": {"type": "gooch", "preset": "paper"}},
        "sensor": CAM.sensor_dict(pixel_format="rgba"),
    })
    img = np.array(mi.render(scene))
    assert img.shape == (32, 32, 4)
    dist, n, _, pixel = _sphere_rays(CAM)
    inner, outer = dist < R - 1.5 * pixel, dist > R + 3 * pixel
    assert inner.sum() > 100 and outer.sum() > 500
    # Gooch (paper preset b = 0.5, y = 0.25, α = 0.25, β = 0.55) of the exact sphere, by hand:
    # L = (1, 1, 1)/√3, t = (1 + L·N)/2, k_warm = (y, y, 0) + β·k_d, k_cool = (0, 0, b) + α·k_d
    kd = np.array(ALBEDO)
    t = (1 + n @ (np.ones(3) / np.sqrt(3)))[..., None] / 2
    ref = t * (np.array([0.25, 0.25, 0.0]) + 0.55 * kd) + (1 - t) * (np.array([0.0, 0.0, 0.5]) + 0.25 * kd)
    err = np.abs(img[..., :3] - ref).max(-1)[inner]
    # a 32³ voxelised sphere: its normals are a few degrees off (measured: max 0.028, median 0.0043)
    assert err.max() < 0.035 and np.median(err) < 0.006, (err.max(), np.median(err))
    # alpha is the coverage: opaque inside, empty 3 px outside (measured 0.999 and 0.0044), white there
    assert img[..., 3][inner].min() > 0.998 and img[..., 3][outer].max() < 0.01
    assert np.abs(img[..., :3][outer] - 1.0).max() < 0.01


def test_cli_render_field(fit_file, tmp_path, capsys):
    _, path = fit_file
    out = tmp_path / "toon"
    code = cli.main(["--quiet", "render", str(path), "--style", "toon", "--light", "point:2,2,3",
                     "--views", "orbit:2", "--res", "24", "--param", "rim=0.3", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    pngs = sorted(out.glob("toon_*.png"))
    assert len(pngs) == 2 and (out / "render.json").is_file()
    # toon (levels 0.1 / 1 split at L·N = 0.4) plus the rim 0.3·(1 − N·V)^4 of the exact sphere, by hand
    kd = np.array(ALBEDO)
    for cam, png in zip(orbit_views(load_field(path), 2, 24), pngs):
        im = iio.imread(png).astype(int)
        assert im.shape == (24, 24, 3)
        dist, n, v, pixel = _sphere_rays(cam)
        l = np.array([2.0, 2.0, 3.0]) - n * R  # towards the light from the exact surface point
        ndl = np.sum(n * l, -1) / np.linalg.norm(l, axis=-1)
        ref = kd * np.where(ndl >= 0.4, 1.0, 0.1)[..., None] + 0.3 * (1 - np.sum(n * v, -1))[..., None] ** 4
        inner = (dist < R - 1.5 * pixel) & (np.abs(ndl - 0.4) > 0.1)  # away from the band edge
        outer = dist > R + 3 * pixel
        assert inner.sum() > 30
        err = np.abs(im - srgb8(ref)).max(-1)[inner]
        assert err.max() <= TOON_MAX_ERR_8BIT, err.max()
        assert np.all(im[outer] == 255)
    code = cli.main(["--quiet", "render", str(path), "--style", "normal", "--views", "orbit:1", "--res", "16",
                     "--out", str(tmp_path / "n")])
    assert code == 0 and (tmp_path / "n" / "normal_000.exr").is_file()
    code = cli.main(["render", str(path), "--views", "test", "--out", str(tmp_path / "t")])
    assert code == 2 and "--dataset" in capsys.readouterr().err
    code = cli.main(["render", str(path), "--style", "rgb", "--views", "orbit:1", "--out", str(tmp_path / "r")])
    assert code == 2 and "npr-mi fit" in capsys.readouterr().err


def test_npr_integrator_field_file_errors_and_relative_paths(fit_file, tmp_path):
    _, path = fit_file
    with pytest.raises(Exception, match="no such file"):
        mi.load_dict({"type": "npr", "field": str(tmp_path / "missing.npz")})
    # a path relative to the XML file resolves next to it
    xml = tmp_path / "scene.xml"
    (tmp_path / "f.npz").write_bytes(path.read_bytes())
    xml.write_text('<scene version="3.0.0"><integrator type="npr"><string name="field" value="f.npz"/>'
                   '<bsdf type="toon"/></integrator></scene>')
    scene = mi.load_file(str(xml))
    assert "f.npz" in str(scene.integrator())


def test_cli_render_rgb_is_the_albedo_under_a_unit_ambient_light(tmp_path, capsys):
    # a field under one constant white light L_a = 1 (no shadows, no occlusion or bounce): a
    # Lambertian surface sends ρ·L_a = its albedo to the camera, so covered pixels show exactly the albedo
    from dataclasses import replace

    from npr_mi.fit import FitConfig

    f = field_from_sdf(sphere_sdf(radius=R), res=32, albedo=ALBEDO)
    cfg = FitConfig(ambient_occlusion=False, interreflection=False)
    f = replace(f, meta={"fit_config": cfg.to_dict(), "background": [1.0, 1.0, 1.0],
                         "lights": [{"type": "constant", "radiance": [1.0, 1.0, 1.0]}]})
    path = save_field(f, tmp_path / "lit.npz")
    out = tmp_path / "rgb"
    code = cli.main(["--quiet", "render", str(path), "--style", "rgb", "--views", "orbit:2", "--res", "24",
                     "--background", "0,0,1", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    for cam, png in zip(orbit_views(load_field(path), 2, 24), sorted(out.glob("rgb_*.png"))):
        im = iio.imread(png).astype(int)
        dist, _, _, pixel = _sphere_rays(cam)
        inner, outer = dist < R - 1.5 * pixel, dist > R + 3 * pixel
        assert inner.sum() > 30 and outer.sum() > 300
        assert np.abs(im[inner] - srgb8(ALBEDO)).max() <= 1
        assert np.abs(im[outer] - srgb8([0.0, 0.0, 1.0])).max() <= 1  # the background asked for
