"""The ``npr`` integrator: a pixel equals the style's formula; mesh path vs field path."""
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data.cameras import Camera, look_at
from npr_mi.shading import GOOCH_PAPER, analytic_sphere_aovs, shade_aovs
from npr_mi.shading.lights import parse_light

CAM = Camera(look_at((0.6, 1.1, 4.2)), 40, 40, np.radians(45))
ALBEDO = (0.8, 0.3, 0.2)


def sensor():
    s = CAM.sensor_dict(spp=1, sampler="stratified")
    s["sampler"]["jitter"] = False  # one ray through each pixel centre, as Camera.rays()
    return s


def render(shape, bsdf, light=None, emitters=None, background=None):
    integ = {"type": "npr"}
    if light is not None:
        integ["light"] = light
    if background is not None:
        integ["background"] = {"type": "rgb", "value": background}
    scene = {"type": "scene", "integrator": integ, "sensor": sensor(), "obj": dict(shape, bsdf=bsdf)}
    scene.update(emitters or {})
    scene = mi.load_dict(scene)
    return np.array(mi.render(scene)), scene


BSDFS = {
    "blinn_phong": {"type": "blinn_phong", "shininess": 40.0, "specular": 0.6},
    "specular_only": {"type": "specular_only", "shininess": 1000.0},
    "gooch": {"type": "gooch", "preset": "paper", "specular": 0.3},
    "toon": {"type": "toon", "thresholds": "0.0, 0.5", "levels": "0.1, 0.5, 1", "rim": 0.4, "specular": 0.5},
}


@pytest.mark.parametrize("light", ["point:2,2,3", "dir:-1,-1,-1", "headlight"])
@pytest.mark.parametrize("kind", sorted(BSDFS))
def test_mesh_path_equals_field_path_on_analytic_sphere(kind, light):
    """Mitsuba's exact sphere through the npr integrator vs the analytic AOVs through shade_aovs.

    Both see the same rays and call the same formula; the only differences are
    float32 rounding of the intersection (~1e-6), hence atol 1e-4.  Toon's hard
    edges may flip where L·N lies within 1e-4 of a threshold: those pixels are
    excluded.
    """
    bsdf = dict(BSDFS[kind], albedo={"type": "rgb", "value": list(ALBEDO)})
    img, scene = render({"type": "sphere", "radius": 1.0}, bsdf, light)
    aovs = analytic_sphere_aovs(CAM, radius=1.0, albedo=ALBEDO)
    ref = shade_aovs(aovs, scene.shapes()[0].bsdf().params, light, CAM)
    hit = aovs["opacity"] > 0
    assert img.shape == (40, 40, 4)
    np.testing.assert_array_equal(img[..., 3], aovs["opacity"])
    keep = hit.copy()
    if kind == "toon":
        o, d = CAM.rays()
        p = o + aovs["depth"][..., None] * d
        lv = np.asarray(parse_light(light).to_light(mi.Point3f(*p.reshape(-1, 3).T.astype(np.float32)),
                                                    mi.Vector3f(*(-d).reshape(-1, 3).T.astype(np.float32)))).T
        ndl = np.sum(lv.reshape(p.shape) * aovs["normal"], -1)
        keep &= (np.abs(ndl) > 1e-4) & (np.abs(ndl - 0.5) > 1e-4)
    np.testing.assert_allclose(img[..., :3][keep], ref[keep], atol=1e-4)
    np.testing.assert_allclose(img[..., :3][~hit], 1.0)  # white background


def _uv_sphere_mesh(nu, nv, bsdf):
    th = np.linspace(0, np.pi, nv + 1)
    ph = np.linspace(0, 2 * np.pi, nu + 1)
    t, p = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], -1).reshape(-1, 3)
    faces = []
    for i in range(nv):
        for j in range(nu):
            a, b = i * (nu + 1) + j, (i + 1) * (nu + 1) + j
            faces += [(a, b, b + 1), (a, b + 1, a + 1)]
    faces = np.array(faces, np.uint32)
    area = np.linalg.norm(np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]]), axis=1)
    faces = faces[area > 1e-12]  # drop the degenerate triangles at the poles
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    mesh = mi.Mesh("uvsphere", len(v), len(faces), props=props, has_vertex_normals=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = v.astype(np.float32).ravel()
    params["vertex_normals"] = v.astype(np.float32).ravel()
    params["faces"] = faces.ravel()
    params.update()
    return mesh


def test_mesh_path_on_tessellated_sphere_within_normal_bound():
    """A UV-sphere mesh (64 × 32, smooth vertex normals) vs the analytic field path, Gooch, directional light.

    With a directional light both paths share L and V, so they differ only by
    the normal: the interpolated normal stays inside the cone of its
    triangle's vertex normals, whose opening is at most the cell diagonal
    Δ = sqrt(Δθ² + Δφ²) ≈ 0.139 rad (the true normal along the same ray lies in
    that cone too, up to the sagitta's tilt, negligible away from grazing
    views: N·V > 0.3).  |ΔL·N| <= |ΔN| <= Δ, and Gooch is linear in L·N with
    slope (k_warm − k_cool)/2 per channel, so |Δcolour| <= Δ·max|k_warm − k_cool|/2.
    """
    nu, nv = 64, 32
    delta = np.hypot(np.pi / nv, 2 * np.pi / nu)
    kd = np.array(ALBEDO)
    p = GOOCH_PAPER
    slope = np.abs((np.array([p.y, p.y, 0]) + p.beta * kd) - (np.array([0, 0, p.b]) + p.alpha * kd)) / 2
    tol = delta * slope  # per channel
    bsdf = {"type": "gooch", "preset": "paper", "albedo": {"type": "rgb", "value": list(ALBEDO)}}
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "npr", "light": "dir:-1,-1,-1"},
                          "sensor": sensor(), "obj": _uv_sphere_mesh(nu, nv, bsdf)})
    img = np.array(mi.render(scene))[..., :3]
    aovs = analytic_sphere_aovs(CAM, radius=1.0, albedo=ALBEDO)
    ref = shade_aovs(aovs, GOOCH_PAPER, "dir:-1,-1,-1", CAM)
    _, d = CAM.rays()
    keep = (aovs["opacity"] > 0) & (np.sum(-d * aovs["normal"], -1) > 0.3)
    assert keep.sum() > 300
    err = np.abs(img[keep] - ref[keep])
    assert np.all(err <= tol + 1e-5), (err.max(0), tol)
    print('tessellated sphere: max error', err.max(0), 'bound', tol)
    assert err.max() > 1e-5  # the tessellation is visible: the mesh path really ran on the mesh


def test_lights_from_scene_emitters_and_parameter_precedence():
    bsdf = {"type": "gooch", "albedo": {"type": "rgb", "value": list(ALBEDO)}}
    aovs = analytic_sphere_aovs(CAM, radius=1.0, albedo=ALBEDO)
    hit = aovs["opacity"] > 0
    emitters = {"sun": {"type": "directional", "direction": [0.0, -1.0, -0.3]},
                "sky": {"type": "constant"}}
    img, scene = render({"type": "sphere"}, bsdf, emitters=emitters)
    ref = shade_aovs(aovs, "gooch", "dir:0,-1,-0.3", CAM)
    np.testing.assert_allclose(img[..., :3][hit], ref[hit], atol=1e-4)
    # a point emitter
    img, _ = render({"type": "sphere"}, bsdf, emitters={"lamp": {"type": "point", "position": [2.0, 3.0, 1.0]}})
    np.testing.assert_allclose(img[..., :3][hit], shade_aovs(aovs, "gooch", "point:2,3,1", CAM)[hit], atol=1e-4)
    # the integrator's own light wins over the scene's emitter
    img, _ = render({"type": "sphere"}, bsdf, light="headlight", emitters=emitters)
    np.testing.assert_allclose(img[..., :3][hit], shade_aovs(aovs, "gooch", "headlight", CAM)[hit], atol=1e-4)
    # no emitter, no parameter: headlight; a pixel equals the formula (no cosine, no shadow)
    img, _ = render({"type": "sphere"}, bsdf)
    np.testing.assert_allclose(img[..., :3][hit], shade_aovs(aovs, "gooch", None, CAM)[hit], atol=1e-4)


def test_xml_light_parameters_and_errors():
    base = """<scene version="3.0.0"><integrator type="npr">{p}</integrator><shape type="sphere"/></scene>"""
    for p in ('<string name="light" value="point:1,2,3"/>', '<point name="light_position" x="1" y="2" z="3"/>',
              '<vector name="light_direction" x="0" y="-1" z="0"/>', '<rgb name="background" value="0.2,0.3,0.4"/>'):
        mi.load_string(base.format(p=p))
    with pytest.raises(Exception, match="light: unknown kind 'spot'"):
        mi.load_string(base.format(p='<string name="light" value="spot:1,2,3"/>'))
    with pytest.raises(Exception, match="nested bsdf: .* is not an NPR style"):
        mi.load_string(base.format(p='<bsdf type="diffuse"/>'))


def test_other_bsdfs_lambert_fallback_and_background():
    img, _ = render({"type": "sphere"}, {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.5}},
                    background=[0.1, 0.2, 0.3])
    aovs = analytic_sphere_aovs(CAM, radius=1.0)
    hit = aovs["opacity"] > 0
    _, d = CAM.rays()
    ndv = np.sum(-d * aovs["normal"], -1)
    np.testing.assert_allclose(img[..., 0][hit], 0.5 * (0.1 + ndv[hit]), atol=1e-4)  # headlight: L = V
    np.testing.assert_allclose(img[..., :3][~hit], np.broadcast_to([0.1, 0.2, 0.3], img[..., :3][~hit].shape))
