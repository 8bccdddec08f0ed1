"""`npr-mi view`: the live viewer, driven in a real headless Chromium (Playwright).

The server runs as a subprocess on a tiny voxelised field (a sphere on a box, 32³,
two albedos) with a hand-written NeRF-layout dataset of two test cameras.  The
browser's canvas is made square (256²) so that the viewer's full frame of dataset
camera ``test 0`` is pixel for pixel the frame ``npr-mi render --views test`` writes
for that camera; every comparison is against that independent reference (the
render verb run in this process from its own command line).
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from npr_mi.cli import main
from npr_mi.data.cameras import Camera, look_at
from npr_mi.field.io import save_field
from npr_mi.field.voxelize import field_from_sdf

pytestmark = pytest.mark.xdist_group("viewer")  # one worker: one server, one browser

CHROMIUM = "/usr/bin/chromium"
SIZE = 256  # canvas and frame size (square, as the dataset's cameras)
#: Largest difference between a screenshot of the canvas and the PNG of the same frame, in 8-bit
#: levels, at every pixel of the compared region.  Measured: 0 (the browser draws the PNG texture
#: 1:1); one level allows for a rounding of another Chromium's colour conversion.
SHOT_TOL = 1
#: Columns at the canvas' right edge left out of the comparison: the control panel's drop shadow
#: falls there (measured: up to 12 levels darker over the last 12 columns, 0 before them).
SHADOW = 12
#: Mean difference (8-bit levels) of the first frame of a recorded orbit video (MP4, lossy) from
#: the frame render writes for that view.  Measured: 0.75; the frame half a turn later: 15.5.
VIDEO_TOL = 3.0


def _sdf(p):
    s = np.linalg.norm(p - np.array([0.0, 0.15, 0.0]), axis=-1) - 0.45
    q = np.abs(p - np.array([0.0, -0.35, 0.0])) - np.array([0.55, 0.2, 0.4])
    b = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
    return np.minimum(s, b)


def _albedo(p):
    return np.where((p[..., 1] > -0.1)[..., None], [0.85, 0.35, 0.25], [0.3, 0.6, 0.85])


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A voxelised field (no fit needed) and a two-camera NeRF-synthetic dataset folder."""
    import imageio.v3 as iio

    root = tmp_path_factory.mktemp("viewer")
    fit = root / "field.npz"
    save_field(field_from_sdf(_sdf, res=32, sigma_max=100.0, albedo=_albedo), fit)
    ds = root / "ds"
    (ds / "test").mkdir(parents=True)
    frames = []
    for i, o in enumerate([(0.4, 1.0, 3.2), (-2.8, 0.6, 1.6)]):
        frames.append({"file_path": f"./test/r_{i}", "transform_matrix": look_at(o, (0.0, 0.0, 0.0)).tolist()})
        img = np.zeros((16, 16, 4), np.uint8)
        img[4:12, 4:12] = 200
        iio.imwrite(ds / "test" / f"r_{i}.png", img)
    (ds / "transforms_test.json").write_text(json.dumps({"camera_angle_x": 0.7, "frames": frames}))
    return {"root": root, "fit": fit, "ds": ds, "out": root / "saved"}


@pytest.fixture(scope="module")
def server(world):
    """``npr-mi view`` on a free port; killed at the end whatever happens."""
    cmd = [sys.executable, "-m", "npr_mi.cli", "--quiet", "view", str(world["fit"]), "--dataset", str(world["ds"]),
           "--port", "0", "--max-res", str(SIZE), "--out", str(world["out"])]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        url, seen, t0 = None, [], time.monotonic()
        while url is None and time.monotonic() - t0 < 90:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                break
            seen.append(line)
            m = re.search(r"npr-mi view: (http://\S+)", line)
            url = m.group(1) if m else None
        assert url, f"the viewer did not start: {''.join(seen)[-2000:]}"
        yield {"url": url, "proc": proc}
    finally:
        proc.terminate()
        try:
            out = proc.communicate(timeout=10)[0]
            if os.environ.get("NPR_MI_VIEWER_DEBUG"):
                print(out)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        try:
            yield b
        finally:
            b.close()


def _reference(world, tmp, style="gooch", extra=()):
    """The PNG ``npr-mi render`` writes for dataset camera 0 at SIZE² (uint8 RGB)."""
    import imageio.v3 as iio

    out = Path(tmp) / f"ref_{style}_{abs(hash(tuple(extra)))}"
    _log(f"reference {style} {extra}")
    rc = main(["--quiet", "render", str(world["fit"]), "--style", style, "--views", "test", "--dataset",
               str(world["ds"]), "--res", str(SIZE), *extra, "--out", str(out)])
    assert rc == 0
    return np.asarray(iio.imread(out / f"{style}_000.png"))[..., :3]


# --------------------------------------------------------- driving the page ---

def _row_input(page, label):
    """The input of the control labelled ``label`` (the number box of a slider)."""
    return page.locator(f'xpath=//label[normalize-space(text())="{label}"]'
                        f'/ancestor::div[contains(@class, "mantine-Flex-root")][1]//input[not(@type="hidden")]').first


def _status(page) -> str:
    texts = page.locator("p").all_inner_texts()
    return next((t for t in texts if " · frame " in t or "error" in t or t.startswith("saved")), "")


def _frame_no(page) -> int:
    m = re.search(r"frame (\d+)", _status(page))
    return int(m.group(1)) if m else 0


_T0 = time.monotonic()


def _log(msg):
    if os.environ.get("NPR_MI_VIEWER_DEBUG"):
        print(f"[{time.monotonic() - _T0:6.1f}s] {msg}", flush=True)


def _wait(page, pred, what, timeout=90.0):
    _log(f"wait {what}")
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}; status: {_status(page)!r}")


def _canvas_shot(page) -> np.ndarray:
    """The canvas as the user sees it (RGB uint8)."""
    import imageio.v3 as iio

    return np.asarray(iio.imread(page.locator("canvas[data-engine]").screenshot()))[..., :3]


def _diff(shot, ref) -> np.ndarray:
    """Per-pixel largest channel difference in 8-bit levels, the panel's shadow left out."""
    return np.abs(shot.astype(np.int16) - ref.astype(np.int16)).max(-1)[:, :SIZE - SHADOW]


def _shows(page, ref, what, timeout=20.0) -> np.ndarray:
    """Wait until the canvas shows ``ref`` (within SHOT_TOL everywhere); return the screenshot.

    The image reaches the screen a moment after the status line says it was sent.
    """
    t0 = time.monotonic()
    while True:
        shot = _canvas_shot(page)
        d = _diff(shot, ref)
        if d.max() <= SHOT_TOL:
            return shot
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"{what}: {np.mean(d > SHOT_TOL):.4f} of the pixels differ by more than "
                                 f"{SHOT_TOL} (max {d.max()}); status {_status(page)!r}")
        time.sleep(0.3)


def _new_frame(page, before: int, size=SIZE):
    _wait(page, lambda: _frame_no(page) > before and f"{size}×{size}" in _status(page), f"frame > {before}")


def _select(page, label, option):
    _row_input(page, label).click()
    page.get_by_role("option", name=option, exact=True).click()


def _set_value(page, label, value):
    box = _row_input(page, label)
    box.fill(str(value))
    box.press("Enter")


def _open(browser, url):
    """A page on the viewer whose canvas is SIZE × SIZE, showing its first full frame."""
    page = browser.new_page(viewport={"width": 600, "height": SIZE})
    # a fixed device-pixel ratio: viser lowers its drawing resolution when software WebGL is slow,
    # which would show the frames blurred
    page.goto(url.rstrip("/") + "/?fixedDpr=1")
    canvas = page.locator("canvas[data-engine]")
    canvas.wait_for(timeout=60000)
    bb = canvas.bounding_box()
    page.set_viewport_size({"width": 600 + SIZE - round(bb["width"]), "height": SIZE})
    _wait(page, lambda: round(canvas.bounding_box()["width"]) == SIZE, "a square canvas", 20)
    for close in page.locator(".mantine-Notification-closeButton").all():
        close.click()  # the "software WebGL" notice sits over the canvas
    _wait(page, lambda: f"{SIZE}×{SIZE}" in _status(page), "the first full frame")
    return page


# ------------------------------------------------------------------- tests ---

def test_frames_follow_the_controls_and_match_render(world, server, browser, tmp_path):
    import imageio.v3 as iio

    page = _open(browser, server["url"])
    try:
        ref = _reference(world, tmp_path)
        assert ref.shape == (SIZE, SIZE, 3)
        obj = ref.min(-1) < 250
        assert obj.mean() > 0.05  # the object is in view
        shot = _shows(page, ref, "first frame of test camera 0")

        # a slider: Gooch b (the blue of the cool colour) from 0.4 to 1.2
        n = _frame_no(page)
        _set_value(page, "b", 1.2)
        _new_frame(page, n)
        ref_b = _reference(world, tmp_path, extra=("--param", "b=1.2"))
        shot_b = _shows(page, ref_b, "gooch b=1.2")
        assert shot_b[obj, 2].mean() > shot[obj, 2].mean() + 20  # the object became bluer

        # the style selector
        n = _frame_no(page)
        _select(page, "style", "toon")
        _new_frame(page, n)
        ref_t = _reference(world, tmp_path, style="toon")
        shot_t = _shows(page, ref_t, "toon")
        assert np.abs(shot_t.astype(int) - shot_b.astype(int)).max() > 60

        # the command line shown reproduces the frame with npr-mi render
        cmd = page.locator("textarea").first
        _wait(page, lambda: "--style toon" in cmd.input_value(), "the render command")
        text = cmd.input_value()
        assert "--views test" in text and f"--res {SIZE}" in text and "toon_000.png" in text
        args = text.split("#")[0].split()[1:]
        out = tmp_path / "from_command"
        args[args.index("--out") + 1] = str(out)
        assert main(["--quiet"] + args) == 0
        from_cmd = np.asarray(iio.imread(out / "toon_000.png"))[..., :3]
        np.testing.assert_array_equal(from_cmd, ref_t)

        # save PNG writes the pixels render writes
        page.get_by_role("button", name="Save PNG").click()
        saved = world["out"] / "view_000.png"
        _wait(page, lambda: saved.is_file(), "the saved PNG", 30)
        np.testing.assert_array_equal(np.asarray(iio.imread(saved))[..., :3], ref_t)

        # an orbit video around the look-at point, starting at the current view
        from npr_mi.video import read_video

        _set_value(page, "video frames", 4)
        page.get_by_role("button", name="Record orbit video").click()
        video = world["out"] / "orbit_000.mp4"
        _wait(page, lambda: video.is_file(), "the orbit video", 60)
        frames = read_video(video)
        assert frames.shape == (4, SIZE, SIZE, 3)
        err0 = np.abs(frames[0].astype(float) - ref_t).mean()
        err2 = np.abs(frames[2].astype(float) - ref_t).mean()
        _log(f"video frame 0 vs render: {err0:.2f} levels; frame 2 (half a turn): {err2:.2f}")
        assert err0 < VIDEO_TOL < err2
    finally:
        page.close()


def test_bad_value_shows_an_error_and_the_server_goes_on(server, browser):
    page = _open(browser, server["url"])
    other = _open(browser, server["url"])  # a second browser at once, with its own camera
    try:
        _select(page, "style", "toon")
        _wait(other, lambda: "toon" in _status(other), "the shared style in the second browser")
        box = _row_input(page, "thresholds")
        box.fill("0.4, x")
        box.press("Enter")
        _wait(page, lambda: "error" in _status(page), "an error message")
        assert "thresholds" in _status(page) and "numbers" in _status(page)
        assert server["proc"].poll() is None  # still running, still answering
        with urllib.request.urlopen(server["url"], timeout=10) as r:
            assert r.status == 200
        # a valid value redraws both browsers
        n1, n2 = _frame_no(page), _frame_no(other)
        box.fill("0.3")
        box.press("Enter")
        _wait(page, lambda: "error" not in _status(page) and _frame_no(page) > n1 + 1, "frames after the fix")
        _wait(other, lambda: _frame_no(other) > n2 + 1, "frames in the second browser")
    finally:
        page.close()
        other.close()


def test_viser_camera_conversion_round_trip_and_projection():
    from npr_mi.viewer.camera import camera_from_viser, quat_to_matrix, viser_pose

    cam = Camera(look_at((0.7, 1.2, 2.9), (0.1, -0.2, 0.0)), 64, 48, np.radians(50))
    pose = viser_pose(cam, target=(0.1, -0.2, 0.0))
    # the look-at point sits on the optical axis: it projects to the image centre
    px, _ = cam.project(np.asarray(pose["look_at"])[None])
    np.testing.assert_allclose(px[0], [32, 24], atol=1e-9)
    # viser's convention (OpenCV axes: +z forward, +y down): build its quaternion from the pose
    z = pose["look_at"] - pose["position"]
    z /= np.linalg.norm(z)
    y = -pose["up_direction"] + np.dot(pose["up_direction"], z) * z
    y /= np.linalg.norm(y)
    R = np.stack([np.cross(y, z), y, z], axis=1)
    w = 0.5 * np.sqrt(1 + np.trace(R))
    wxyz = [w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)]
    np.testing.assert_allclose(quat_to_matrix(wxyz), R, atol=1e-12)
    back = camera_from_viser(pose["position"], wxyz, pose["fov"], 64, 48)
    np.testing.assert_allclose(back.c2w, cam.c2w, atol=1e-9)
    assert back.fov_x == pytest.approx(cam.fov_x, abs=1e-12)
    # a point above the centre (world up) is drawn above the centre row
    up_px, _ = back.project(np.asarray(pose["look_at"])[None] + 0.1 * np.array([[0.0, 1.0, 0.0]]))
    assert up_px[0, 1] < 24


def test_controls_come_from_the_parameter_classes():
    from npr_mi.edges.creases import CreaseConfig
    from npr_mi.shading.formulas import STYLES, GoochParams, ToonParams
    from npr_mi.viewer.controls import param_specs

    for name, (_, cls) in STYLES.items():
        specs = {s.name: s for s in param_specs(cls)}
        assert set(specs) == {f for f in cls.__dataclass_fields__}, name
        for s in specs.values():
            assert s.default == getattr(cls(), s.name) or s.kind == "floats"
            if s.kind == "float":
                assert s.lo <= s.default <= s.hi
    g = {s.name: s for s in param_specs(GoochParams)}
    assert g["b"].lo == 0.0  # GoochParams refuses negative values
    t = {s.name: s for s in param_specs(ToonParams)}
    assert (t["spot_threshold"].lo, t["spot_threshold"].hi) == (0.0, 1.0)  # its validation says [0, 1]
    assert t["thresholds"].kind == "floats" and t["levels"].default == "0.1, 1"
    c = {s.name: s for s in param_specs(CreaseConfig)}
    assert c["directions"].choices == (2, 4) and (c["along"].lo, c["along"].hi) == (1, 5)
    assert c["normals"].kind == "choice" and "grid" in c["normals"].choices


def test_parameter_changes_compile_and_march_nothing(world):
    """The viewer's frames: a new parameter value, light or background re-shades the camera's AOVs
    (no new march, no new kernel) and gives the pixels of a fresh FrameRenderer."""
    import drjit as dr

    from npr_mi.edges import LinesConfig
    from npr_mi.field.io import load_field
    from npr_mi.frame import FrameRenderer
    from npr_mi.stylize import style_params
    from npr_mi.viewer.frames import ViewFrames

    field = load_field(world["fit"])
    fr = ViewFrames(field)
    cam = Camera(look_at((0.4, 1.0, 3.2)), 48, 48, 0.7)
    lines = LinesConfig(edges="sobel")

    def frame(params, light, bg):
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        try:
            dr.kernel_history()
            fr.background = bg
            img = fr.render(cam, "gooch", params=params, lines=lines, light=light)
            return img, {k["hash"] for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT}
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)

    a, warm = frame(style_params("gooch", {"b": 0.4}), "dir:-0.5,-1,-0.6", (1.0, 1.0, 1.0))
    p2, l2, bg2 = style_params("gooch", {"b": 1.3, "y": 0.1}), "dir:0.3,-1,0.2", (0.2, 0.3, 0.4)
    b, again = frame(p2, l2, bg2)
    assert again, "no kernel ran"
    assert again <= warm, f"a parameter change compiled {len(again - warm)} new kernel(s)"
    assert fr.marches == 1  # the second frame re-shaded the first one's AOVs
    assert np.abs(a - b).max() > 0.1
    fresh = FrameRenderer(field, background=bg2).render(cam, "gooch", params=p2, lines=lines, light=l2)
    np.testing.assert_array_equal(b, fresh)


def test_command_line_draws_the_settings(world, tmp_path):
    """The command the panel shows, run by the render verb, draws what FrameRenderer draws."""
    import imageio.v3 as iio

    from npr_mi.edges import LinesConfig
    from npr_mi.field.io import load_field
    from npr_mi.frame import FrameRenderer
    from npr_mi.images import to_uint8
    from npr_mi.stylize import orbit_views, style_params
    from npr_mi.viewer.controls import ViewSettings

    s = ViewSettings(style="toon", params=style_params("toon", {"thresholds": (0.0, 0.5), "levels": (0.1, 0.5, 1.0),
                                                                  "rim": 0.3}),
                     lines=LinesConfig(edges="sobel", line_weight=(2.0, 1.0)).validate(), light="dir:0.3,-1,-0.2",
                     background=(0.9, 0.95, 1.0))
    out = tmp_path / "cmd"
    text = s.command(world["fit"], "orbit:2", res=32, out=str(out))
    for flag in ("--param thresholds=0,0.5", "--param levels=0.1,0.5,1", "--param rim=0.3", "--edges sobel",
                 "--line-weight 2,1", "--light dir:0.3,-1,-0.2", "--background 0.9,0.95,1"):
        assert flag in text, (flag, text)
    assert main(["--quiet"] + text.split()[1:]) == 0
    field = load_field(world["fit"])
    want = FrameRenderer(field, background=s.background).render(orbit_views(field, 2, 32)[0], **s.render_args())
    np.testing.assert_array_equal(np.asarray(iio.imread(out / "toon_000.png"))[..., :3], to_uint8(want))


def test_view_refuses_bad_input(world, tmp_path, capsys):
    import socket

    assert main(["view", str(tmp_path / "missing.npz")]) == 2
    assert "missing.npz" in capsys.readouterr().err
    assert main(["view", str(world["fit"]), "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        assert main(["view", str(world["fit"]), "--port", str(port)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("npr-mi: error:") and str(port) in err and err.count("\n") == 1
