"""Rendering a field (voxelised analytic sphere): the npr integrator's field mode and `npr-mi render`."""
import imageio.v3 as iio
import mitsuba as mi
import numpy as np
import pytest

from npr_mi import cli
from npr_mi.data.cameras import Camera, look_at
from npr_mi.field.io import save_field
from npr_mi.field.march import render_aovs
from npr_mi.field.voxelize import field_from_sdf, sphere_sdf
from npr_mi.shading import GOOCH_PAPER, analytic_sphere_aovs, shade_aovs

CAM = Camera(look_at((0.5, 0.8, 4.0)), 32, 32, np.radians(45))
ALBEDO = (0.8, 0.3, 0.2)
R = 0.8


@pytest.fixture(scope="module")
def fit_file(tmp_path_factory):
    f = field_from_sdf(sphere_sdf(radius=R), res=32, albedo=ALBEDO, roughness=0.2)
    path = tmp_path_factory.mktemp("field") / "sphere.npz"
    save_field(f, path)
    return f, path


def test_npr_integrator_field_mode_is_shade_aovs_of_the_field(fit_file):
    field, path = fit_file
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "npr", "field": str(path), "light": "dir:-1,-1,-1",
                       "style": {"type": "gooch", "preset": "paper"}},
        "sensor": CAM.sensor_dict(pixel_format="rgba"),
    })
    img = np.array(mi.render(scene))
    aovs = render_aovs(field, CAM, aovs=("normal", "opacity", "albedo", "roughness"))
    ref = shade_aovs(aovs, GOOCH_PAPER, "dir:-1,-1,-1", CAM)
    assert img.shape == (32, 32, 4)
    # same AOVs, same formula; the integrator's camera comes back from the sensor's
    # float32 transform, which moves rays by ~1e-7 (hence 1e-5, not exact equality)
    np.testing.assert_allclose(img[..., :3], ref, atol=1e-5)
    np.testing.assert_allclose(img[..., 3], aovs["opacity"], atol=1e-5)

    # against the analytic sphere: Gooch is linear in L·N with slope (k_warm - k_cool)/2 and
    # |Δ(L·N)| <= |ΔN| for a shared directional L, so each pixel differs by at most
    # slope·|N_field - N_exact| (+ the background share (1 - opacity) of the soft blend).
    exact = analytic_sphere_aovs(CAM, radius=R, albedo=ALBEDO)
    ref_exact = shade_aovs(exact, GOOCH_PAPER, "dir:-1,-1,-1", CAM)
    m = (exact["opacity"] > 0) & (aovs["opacity"] > 0.99)
    assert m.sum() > 150
    kd = np.array(ALBEDO)
    p = GOOCH_PAPER
    slope = np.abs((np.array([p.y, p.y, 0]) + p.beta * kd) - (np.array([0, 0, p.b]) + p.alpha * kd)) / 2
    dn = np.linalg.norm(aovs["normal"][m] - exact["normal"][m], axis=-1, keepdims=True)
    bound = slope * dn + (1 - aovs["opacity"][m])[:, None] + 1e-5
    err = np.abs(img[..., :3][m] - ref_exact[m])
    assert np.all(err <= bound), (err.max(), bound.min())
    assert np.median(dn) < 0.2  # a 32^3 voxelised sphere: trilinear-gradient normals ~6° off (median)


def test_cli_render_field(fit_file, tmp_path, capsys):
    _, path = fit_file
    out = tmp_path / "toon"
    code = cli.main(["--quiet", "render", str(path), "--style", "toon", "--light", "point:2,2,3",
                     "--views", "orbit:2", "--res", "24", "--param", "rim=0.3", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    pngs = sorted(out.glob("toon_*.png"))
    assert len(pngs) == 2 and (out / "render.json").is_file()
    im = iio.imread(pngs[0])
    assert im.shape == (24, 24, 3) and im[0, 0].tolist() == [255, 255, 255] and im[12, 12].max() < 255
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
