"""npr_mi.frame: one stylised frame, the same pixels as the render verb, no recompilation per frame."""
import imageio.v3 as iio
import numpy as np
import pytest

from npr_mi.data.cameras import Camera, look_at
from npr_mi.edges import LinesConfig, lines_for_view
from npr_mi.edges.compose import compose_gooch, compose_lines, compose_toon
from npr_mi.field.io import save_field
from npr_mi.field.march import render_aovs
from npr_mi.field.normals import smoothed_normals
from npr_mi.jit import jit_kernels
from npr_mi.field.voxelize import field_from_sdf
from npr_mi.frame import FrameRenderer, srgb_encoded
from npr_mi.images import to_uint8
from npr_mi.shading.field import needed_aovs, shade_aovs
from npr_mi.shading.formulas import style_of
from npr_mi.stylize import aov_picture, render_fit, style_params

FOV = np.radians(40.0)
VIEWS = [(2.6, 2.1, 3.0), (3.2, 1.6, -2.4), (-2.0, 2.8, 2.9)]
BG = (0.2, 0.3, 0.9)
GOOCH_LINES = LinesConfig(edges="scan-opacity", creases="volume", line_weight=(2.0, 1.0))


def box_sdf(b):
    def f(p):
        q = np.abs(p) - b
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)
    return f


@pytest.fixture(scope="module")
def cube():
    f = field_from_sdf(box_sdf(0.5), res=32, sigma_max=200.0, albedo=(0.7, 0.5, 0.3))
    f.normal = smoothed_normals(f.sigma, 1.0, 20.0)  # a normal grid, as a fit stores: creases "both"
    f.invalidate()
    return f


def cam_at(pos, size=48):
    return Camera(look_at(pos), size, size, FOV)


def by_hand(field, cam, style, lines, light=None, params=None):
    """The frame composed from the pipeline's pieces (AOVs → shading → line detectors → compositing)."""
    p = style_of(params if params is not None else style) if style not in ("lines", "normal") else None
    if style == "normal":
        return aov_picture(render_aovs(field, cam, aovs=("normal", "opacity")), "normal", BG)
    names = () if style == "lines" else needed_aovs(p, light, field.roughness is not None)
    names = tuple(dict.fromkeys(names + lines.aovs()))
    aovs = render_aovs(field, cam, aovs=names) if names else {}
    out = lines_for_view(field, cam, lines.edges, lines.creases, lines.line_weight, lines.line_style,
                         aovs=aovs)
    if style == "lines":
        return compose_lines(out["silhouette"], out["crease"], shape=(cam.height, cam.width), background=BG)
    img = shade_aovs(aovs, p, light, cam, BG)
    return (compose_gooch if style == "gooch" else compose_toon)(img, out["silhouette"], out["crease"])


@pytest.mark.parametrize("style, lines", [
    ("gooch", GOOCH_LINES),
    ("toon", LinesConfig(edges="sobel", creases="sobel")),
    ("lines", LinesConfig(edges="scan-sigma", creases="volume")),
    ("normal", LinesConfig()),
])
def test_frame_is_the_pipeline_composed(cube, style, lines):
    fr = FrameRenderer(cube, background=BG)
    cam = cam_at(VIEWS[0])
    img = fr.render(cam, style, lines=lines, light="dir:-0.5,-1,-0.6" if style != "normal" else None)
    ref = by_hand(cube, cam, style, lines, light="dir:-0.5,-1,-0.6" if style != "normal" else None)
    assert img.shape == (48, 48, 3) and img.dtype == np.float32
    np.testing.assert_array_equal(img, ref)
    # the object is there (shaded styles) and dark lines are drawn (line styles)
    changed = (np.abs(img - np.asarray(BG, np.float32)).max(-1) > 0).sum()
    assert changed > (60 if style == "lines" else 300)
    if lines.active:
        assert (img.max(-1) < 0.1).sum() > 40


def test_render_verb_writes_the_frames_pixels(cube, tmp_path):
    path = save_field(cube, tmp_path / "cube.npz")
    render_fit(path, "gooch", tmp_path / "out", views="orbit:2", res=40, background=BG, lines=GOOCH_LINES,
               params={"preset": "paper"}, light="dir:0,-1,0")
    from npr_mi.stylize import orbit_views

    fr = FrameRenderer(cube, background=BG)
    for i, cam in enumerate(orbit_views(cube, 2, 40)):
        img = fr.render(cam, "gooch", params={"preset": "paper"}, lines=GOOCH_LINES, light="dir:0,-1,0")
        png = iio.imread(tmp_path / "out" / f"gooch_{i:03d}.png")
        np.testing.assert_array_equal(png, to_uint8(img, srgb=srgb_encoded("gooch")))
        assert len(np.unique(png.reshape(-1, 3), axis=0)) > 20


def test_params_as_dict_or_object_and_res(cube):
    fr = FrameRenderer(cube, background=BG)
    cam = cam_at(VIEWS[1])
    a = fr.render(cam, "blinn_phong", params={"shininess": "8"})
    b = fr.render(cam, "blinn_phong", params=style_params("blinn_phong", {"shininess": 8}))
    c = fr.render(cam, "blinn_phong")
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.05  # a broader highlight
    small = fr.render(cam, "gooch", res=24)
    np.testing.assert_array_equal(small, fr.render(cam.with_resolution(24), "gooch"))
    with pytest.raises(ValueError, match="^style"):
        fr.render(cam, "watercolour")
    with pytest.raises(ValueError, match="does not belong to style 'toon'"):
        fr.render(cam, "toon", params=style_of("gooch"))
    with pytest.raises(ValueError, match="^params: style 'normal' takes no parameters"):
        fr.render(cam, "normal", params={"shininess": 3})
    with pytest.raises(ValueError, match="^style: 'rgb' needs a field written by npr-mi fit"):
        fr.render(cam, "rgb")


def _compiled(fn):
    hist = jit_kernels(fn)
    return len(hist), sum(1 for k in hist if not k["cache_hit"])


def test_parameter_and_camera_changes_compile_nothing(cube):
    fr = FrameRenderer(cube, background=BG)
    fr.render(cam_at(VIEWS[0]), "gooch", lines=GOOCH_LINES)  # warm
    lines2 = LinesConfig(edges="scan-opacity", creases="volume", line_weight=(3.0, 1.0),
                         crease={"crease_angle": 40.0}, scan={"alpha_min": 0.2})
    ran, new = _compiled(lambda: fr.render(cam_at(VIEWS[0]), "gooch", params={"alpha": 0.3, "b": 0.6},
                                           lines=lines2, light="dir:-0.5,-1,-0.6"))
    assert ran >= 3 and new == 0
    ran, new = _compiled(lambda: fr.render(cam_at(VIEWS[1]), "gooch", lines=GOOCH_LINES))
    assert ran >= 3 and new == 0
    ran, new = _compiled(lambda: fr.render(cam_at(VIEWS[2], size=56), "gooch", lines=GOOCH_LINES))
    assert ran >= 3 and new == 0


def test_degenerate_cameras_give_finite_frames(cube):
    fr = FrameRenderer(cube, background=BG)
    bg = np.asarray(BG, np.float32)
    away = Camera(look_at((0.0, 0.0, 3.0), target=(0.0, 0.0, 6.0)), 32, 32, FOV)  # looking away
    img = fr.render(away, "gooch", lines=GOOCH_LINES)
    assert np.all(img == bg)
    inside = Camera(look_at((0.05, 0.02, 0.1)), 32, 32, FOV)  # the eye inside the object
    one = cam_at(VIEWS[0], size=1)  # one pixel
    for cam in (inside, one):
        for style in ("gooch", "toon", "lines", "depth"):
            img = fr.render(cam, style, lines=GOOCH_LINES if style != "depth" else None)
            assert img.shape == (cam.height, cam.width, 3) and np.all(np.isfinite(img))
            assert img.min() >= 0.0 and img.max() <= 1.0


def test_frames_from_several_threads_match_one_thread(cube):
    from concurrent.futures import ThreadPoolExecutor

    fr = FrameRenderer(cube, background=BG)
    cams = [cam_at(p, size=32) for p in VIEWS]
    ref = [fr.render(c, "gooch", lines=GOOCH_LINES) for c in cams]
    with ThreadPoolExecutor(3) as ex:
        got = list(ex.map(lambda c: fr.render(c, "gooch", lines=GOOCH_LINES), cams * 2))
    for a, b in zip(got, ref * 2):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(ref[0], ref[1])


def test_a_coarser_march_step_is_the_aovs_of_that_step(cube):
    """``step`` reaches the frozen AOV march: the AOVs are render_aovs' at that step, a little off
    the default half-voxel step's, and a bad step is refused by name."""
    vs = float(np.min(cube.voxel_size))
    cam = cam_at(VIEWS[2])
    names = ("depth", "normal", "opacity")
    coarse = FrameRenderer(cube, background=BG, step=vs).aovs(cam, names)
    fine = FrameRenderer(cube, background=BG).aovs(cam, names)
    ref = render_aovs(cube, cam, aovs=names, step=vs)
    for k in names:
        np.testing.assert_allclose(coarse[k], ref[k], atol=1e-6, err_msg=k)
    on = fine["opacity"] > 0.5
    dz = np.abs(coarse["depth"] - fine["depth"])[on]
    assert 0.0 < dz.max() < 0.5 * vs  # another quadrature, the same surface
    img = FrameRenderer(cube, background=BG, step=vs).render(cam, "gooch", lines=GOOCH_LINES)
    assert np.all(np.isfinite(img)) and (img.max(-1) < 0.1).sum() > 40  # lines still drawn
    with pytest.raises(ValueError, match="step"):
        FrameRenderer(cube, step=0.0)
    with pytest.raises(ValueError, match="step"):
        FrameRenderer(aov_fn=lambda cam, names: {}, step=vs)
