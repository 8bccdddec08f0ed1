"""Camera model: conventions, projection against Mitsuba's renderer, camera sets."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data import Camera, look_at, orbit_cameras, sphere_cameras


def test_look_at_is_opengl_convention():
    m = look_at([0, 0, 4], [0, 0, 0])
    np.testing.assert_allclose(m[:3, :3], np.eye(3), atol=1e-12)  # looks down -z, +y up, +x right
    np.testing.assert_allclose(m[:3, 3], [0, 0, 4])


def test_look_at_up_parallel_to_view_is_finite():
    m = look_at([0, 5, 0], [0, 0, 0], up=[0, 1, 0])
    assert np.all(np.isfinite(m))
    np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(-m[:3, 2], [0, -1, 0], atol=1e-12)


def test_rays_and_project_are_inverse():
    cam = Camera(look_at([1.0, 2.0, 3.5]), 40, 30, np.radians(50))
    o, d = cam.rays()
    pts = o + 2.7 * d
    px, depth = cam.project(pts.reshape(-1, 3))
    ys, xs = np.meshgrid(np.arange(30) + 0.5, np.arange(40) + 0.5, indexing="ij")
    np.testing.assert_allclose(px[:, 0], xs.ravel(), atol=1e-9)
    np.testing.assert_allclose(px[:, 1], ys.ravel(), atol=1e-9)
    np.testing.assert_allclose(depth, 2.7, rtol=1e-12)


def test_points_behind_camera_project_to_nan():
    cam = Camera(look_at([0, 0, 4]), 16, 16, np.radians(40))
    px, _ = cam.project(np.array([[0.0, 0.0, 5.0]]))
    assert np.all(np.isnan(px))


@pytest.mark.parametrize("origin", [[0.3, 0.5, 4.0], [-3.0, 1.0, -2.5]])
def test_projection_matches_mitsuba_render(origin):
    cam = Camera(look_at(origin), 64, 48, np.radians(40))
    centre = np.array([0.5, 0.2, 0.1])
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "aov", "aovs": "dd:depth"},
        "sensor": cam.sensor_dict(spp=16, pixel_format="rgb"),
        "ball": {"type": "sphere", "center": centre.tolist(), "radius": 0.1},
    })
    depth = np.array(mi.render(scene))[..., -1]
    w = (depth > 0).astype(float)
    ys, xs = np.nonzero(w)
    wc = w[ys, xs]
    centroid = np.array([np.sum((xs + 0.5) * wc), np.sum((ys + 0.5) * wc)]) / wc.sum()
    px, d = cam.project(centre[None])
    assert np.linalg.norm(px[0] - centroid) < 0.5
    # Mitsuba's depth AOV is the distance along the ray, like ours (the fully covered
    # pixel nearest the centre sees the front of the ball)
    assert d[0] - 0.1 - 0.01 < depth.max() < d[0]


def test_sphere_cameras_spread_and_reproducible():
    a = sphere_cameras(48, 4.5, np.radians(45), 32, seed=3)
    b = sphere_cameras(48, 4.5, np.radians(45), 32, seed=3)
    c = sphere_cameras(48, 4.5, np.radians(45), 32, seed=4)
    pa = np.array([x.origin for x in a])
    assert np.allclose(pa, [x.origin for x in b])
    assert not np.allclose(pa, [x.origin for x in c])
    np.testing.assert_allclose(np.linalg.norm(pa, axis=1), 4.5)
    assert abs(pa.mean(axis=0)).max() < 0.3  # balanced over the sphere
    assert pa[:, 1].max() > 4.0 and pa[:, 1].min() < -4.0  # reaches both poles
    for cam in a:  # all look at the origin
        np.testing.assert_allclose(cam.forward, -cam.origin / 4.5, atol=1e-9)


def test_orbit_cameras_consecutive():
    cams = orbit_cameras(16, 4.0, np.radians(45), 32, elevation_deg=30)
    p = np.array([c.origin for c in cams])
    np.testing.assert_allclose(p[:, 1], 4.0 * np.sin(np.radians(30)))
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    np.testing.assert_allclose(steps, steps[0])


@pytest.mark.parametrize("kw,arg", [({"width": 0}, "width"), ({"fov_x": 0.0}, "fov_x"),
                                    ({"fov_x": np.pi}, "fov_x"), ({"c2w": np.eye(3)}, "c2w")])
def test_invalid_camera_names_argument(kw, arg):
    base = dict(c2w=np.eye(4), width=8, height=8, fov_x=0.8)
    base.update(kw)
    with pytest.raises(ValueError, match=arg):
        Camera(**base)


def test_sensor_has_fov_and_resolution():
    cam = Camera(look_at([0, 0, 4]), 40, 20, np.radians(60))
    s = cam.sensor()
    assert tuple(s.film().size()) == (40, 20)
    p = mi.traverse(s)
    assert abs(float(dr.ravel(p["x_fov"])[0]) - 60.0) < 1e-3


# ------------------------------------------------ general pinhole intrinsics ---
def _general():
    return Camera.from_intrinsics(look_at([0.4, 1.0, 3.0], [0.1, 0.0, 0.2]), 48, 36, fx=52.0, fy=45.0,
                                  cx=20.5, cy=21.0)


def test_general_intrinsics_rays_project_and_K():
    cam = _general()
    np.testing.assert_allclose(cam.K, [[52.0, 0, 20.5], [0, 45.0, 21.0], [0, 0, 1]])
    assert cam.focal == pytest.approx(52.0) and not cam.centred
    assert Camera(np.eye(4), 8, 6, 0.9).centred
    # a point on the principal ray projects to the principal point
    p = cam.origin + 2.0 * cam.forward
    px, d = cam.project(p[None])
    np.testing.assert_allclose(px[0], [20.5, 21.0], atol=1e-9)
    assert d[0] == pytest.approx(2.0)
    # OpenCV reference: u = fx x / z + cx, v = fy y / z + cy in the camera frame (y down, z forward)
    X = np.array([0.7, -0.3, 0.4])
    pc = (cam.c2w[:3, :3] @ np.diag([1.0, -1.0, -1.0])).T @ (X - cam.origin)
    np.testing.assert_allclose(cam.project(X[None])[0][0],
                               [52.0 * pc[0] / pc[2] + 20.5, 45.0 * pc[1] / pc[2] + 21.0], atol=1e-9)
    o, dirs = cam.rays()
    px, _ = cam.project((o + 1.7 * dirs).reshape(-1, 3))
    ys, xs = np.meshgrid(np.arange(36) + 0.5, np.arange(48) + 0.5, indexing="ij")
    np.testing.assert_allclose(px, np.stack([xs.ravel(), ys.ravel()], -1), atol=1e-9)


def test_with_resolution_scales_the_intrinsics():
    half = _general().with_resolution(24)
    assert (half.width, half.height) == (24, 18)
    np.testing.assert_allclose(half.K, [[26.0, 0, 10.25], [0, 22.5, 10.5], [0, 0, 1]])


@pytest.mark.parametrize("kw,arg", [({"fy": 0.0}, "fy"), ({"fy": np.nan}, "fy"), ({"cx": np.inf}, "cx"),
                                    ({"cy": np.nan}, "cy")])
def test_bad_intrinsics_name_the_argument(kw, arg):
    with pytest.raises(ValueError, match=arg):
        Camera(np.eye(4), 8, 8, 0.8, **kw)
    with pytest.raises(ValueError, match="fx"):
        Camera.from_intrinsics(np.eye(4), 8, 8, fx=-1.0)


def test_offcentre_sensor_matches_pixel_directions():
    cam = Camera.from_intrinsics(look_at([0.4, 1.0, 3.0]), 48, 36, fx=50.0, cx=30.0, cy=12.5)
    sensor = cam.sensor()
    for x, y in [(0.5, 0.5), (30.0, 12.5), (47.25, 35.75), (10.0, 30.0)]:
        ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(x / 48, y / 36), mi.Point2f(0.5, 0.5))
        np.testing.assert_allclose(np.array(ray.d).ravel(), cam.pixel_directions(np.array([x, y])), atol=1e-5)
    with pytest.raises(ValueError, match="square pixels"):
        _general().sensor_dict()
