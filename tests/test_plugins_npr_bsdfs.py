"""The NPR BSDF plugins: XML loading with every parameter, errors, Mitsuba's stock integrators."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.shading import formulas as F

ALL_PARAMS = {
    "blinn_phong": """<rgb name="albedo" value="0.8, 0.3, 0.2"/>
        <float name="ambient" value="0.2"/><float name="specular" value="0.4"/>
        <float name="shininess" value="1000"/><float name="roughness" value="0.3"/>""",
    "specular_only": """<rgb name="albedo" value="0.5"/><float name="specular" value="0.8"/>
        <float name="shininess" value="12"/><float name="roughness" value="0.1"/>""",
    "gooch": """<texture type="checkerboard" name="albedo"/><string name="preset" value="paper"/>
        <float name="b" value="0.45"/><float name="y" value="0.3"/><float name="alpha" value="0.2"/>
        <float name="beta" value="0.5"/><float name="specular" value="0.3"/><float name="shininess" value="40"/>
        <float name="roughness" value="0.5"/>""",
    "toon": """<rgb name="albedo" value="0.9, 0.4, 0.1"/><string name="thresholds" value="0.0, 0.5"/>
        <string name="levels" value="0.1, 0.5, 1.0"/><float name="rim" value="0.5"/>
        <float name="rim_power" value="3"/><float name="specular" value="0.6"/>
        <float name="shininess" value="50"/><float name="spot_threshold" value="0.4"/>
        <texture type="checkerboard" name="roughness"><float name="color0" value="0"/>
        <float name="color1" value="0.5"/></texture>""",
}

EXPECTED = {
    "blinn_phong": F.BlinnPhongParams(ambient=0.2, specular=0.4, shininess=1000),
    "specular_only": F.SpecularParams(specular=0.8, shininess=12),
    "gooch": F.GoochParams(b=0.45, y=0.3, alpha=0.2, beta=0.5, specular=0.3, shininess=40),
    "toon": F.ToonParams(thresholds=(0.0, 0.5), levels=(0.1, 0.5, 1.0), rim=0.5, rim_power=3, specular=0.6,
                         shininess=50, spot_threshold=0.4),
}


def load_bsdf(kind, body=""):
    return mi.load_string(f'<bsdf version="3.0.0" type="{kind}">{body}</bsdf>')


@pytest.mark.parametrize("kind", sorted(ALL_PARAMS))
def test_xml_every_parameter(kind):
    b = load_bsdf(kind, ALL_PARAMS[kind])
    assert b.params == EXPECTED[kind]
    assert (b.roughness is not None) and b.albedo is not None
    assert str(b).startswith(type(b).__name__)
    d = load_bsdf(kind)  # defaults
    assert d.params == type(EXPECTED[kind])() or (kind == "gooch" and d.params == F.GOOCH_1998)
    assert d.roughness is None


def test_gooch_preset_and_toon_ambient_shorthand():
    assert load_bsdf("gooch", '<string name="preset" value="paper"/>').params == F.GOOCH_PAPER
    assert load_bsdf("toon", '<float name="ambient" value="0.25"/>').params.levels == (0.25, 1.0)


@pytest.mark.parametrize("kind,body,msg", [
    ("blinn_phong", '<float name="shininess" value="-1"/>', "blinn_phong: shininess: must be >= 0"),
    ("specular_only", '<float name="shininess" value="-5"/>', "specular_only: shininess"),
    ("gooch", '<string name="preset" value="gooch2000"/>', "gooch: preset: unknown Gooch preset"),
    ("gooch", '<float name="alpha" value="-0.1"/>', "gooch: alpha"),
    ("toon", '<string name="thresholds" value="0.5, 0.2"/><string name="levels" value="0.1,0.5,1"/>',
     "toon: thresholds: must be strictly increasing"),
    ("toon", '<string name="thresholds" value="0.2, 0.5"/>', "toon: levels: 2 thresholds make 3 bands"),
    ("toon", '<string name="levels" value="0.1, abc"/>', "toon: levels: expected numbers"),
    ("toon", '<float name="ambient" value="0.2"/><string name="levels" value="0.1,1"/>', "toon: ambient"),
    ("toon", '<float name="shinyness" value="2"/>', "shinyness"),
])
def test_bad_parameters_are_named(kind, body, msg):
    with pytest.raises(Exception, match=msg):
        load_bsdf(kind, body)


def _si(n_pts, rng):
    si = dr.zeros(mi.SurfaceInteraction3f, n_pts)
    wi = rng.normal(size=(n_pts, 3))
    wi[:, 2] = np.abs(wi[:, 2]) + 0.05
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    si.wi = mi.Vector3f(*wi.T.astype(np.float32))
    si.uv = mi.Point2f(*rng.uniform(0, 1, (2, n_pts)).astype(np.float32))
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    return si, wi


@pytest.mark.parametrize("kind", sorted(ALL_PARAMS))
def test_bsdf_interface_consistent(kind):
    """eval = ρ cosθ/π with ρ the style's formula, sample weight = eval/pdf, pdf cosine-weighted."""
    rng = np.random.default_rng(5)
    b = load_bsdf(kind, ALL_PARAMS[kind])
    ctx = mi.BSDFContext()
    si, wi = _si(256, rng)
    bs, w = b.sample(ctx, si, mi.Float(0.3), mi.Point2f(*rng.uniform(0, 1, (2, 256)).astype(np.float32)))
    val, pdf = b.eval_pdf(ctx, si, bs.wo)
    ok = np.array(bs.pdf) > 0
    assert ok.mean() > 0.9
    np.testing.assert_allclose(np.array(pdf)[ok], np.array(bs.pdf)[ok], rtol=1e-4)
    np.testing.assert_allclose(np.array(w).T[ok], (np.array(val).T / np.array(pdf)[:, None])[ok], rtol=2e-4, atol=1e-5)
    # the weight is the style's value for L = wo, V = wi, N = z
    albedo = b.albedo.eval(si)
    rough = b.roughness.eval_1(si)
    fn = F.STYLES[b.style][0]
    rho = fn(mi.Vector3f(0, 0, 1), bs.wo, si.wi, albedo, b.params, rough)
    np.testing.assert_allclose(np.array(w).T[ok], np.array(rho).T[ok], rtol=1e-4, atol=1e-6)
    # below the horizon: nothing
    si.wi = mi.Vector3f(0, 0, -1)
    assert np.all(np.array(b.eval(ctx, si, bs.wo)) == 0)
    assert np.all(np.isfinite(np.array(w)))


SCENE = """<scene version="3.0.0">
    <integrator type="{integrator}"/>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 1, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm"><integer name="width" value="24"/><integer name="height" value="24"/></film>
    </sensor>
    <emitter type="point"><point name="position" x="2" y="3" z="3"/><rgb name="intensity" value="20"/></emitter>
    <shape type="obj"><string name="filename" value="{mesh}"/><bsdf type="{kind}">{params}</bsdf></shape>
    <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/><translate y="-1"/>
        <scale value="3"/></transform><bsdf type="{kind}"/></shape>
</scene>"""


@pytest.fixture(scope="module")
def sphere_obj(tmp_path_factory):
    """A small UV-sphere OBJ with vertex normals."""
    path = tmp_path_factory.mktemp("mesh") / "sphere.obj"
    nu, nv = 24, 12
    th = np.linspace(0, np.pi, nv + 1)
    ph = np.linspace(0, 2 * np.pi, nu + 1)
    lines = []
    for t in th:
        for p in ph:
            x, y, z = np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)
            lines.append(f"v {x:.6f} {y:.6f} {z:.6f}\nvn {x:.6f} {y:.6f} {z:.6f}")
    for i in range(nv):
        for j in range(nu):
            a, b = i * (nu + 1) + j + 1, (i + 1) * (nu + 1) + j + 1
            lines.append(f"f {a}//{a} {b}//{b} {b + 1}//{b + 1}\nf {a}//{a} {b + 1}//{b + 1} {a + 1}//{a + 1}")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("integrator", ["direct", "path"])
@pytest.mark.parametrize("kind", sorted(ALL_PARAMS))
def test_stock_integrators_render(kind, integrator, sphere_obj):
    scene = mi.load_string(SCENE.format(integrator=integrator, kind=kind, mesh=sphere_obj, params=ALL_PARAMS[kind]))
    img = np.array(mi.render(scene, seed=1))
    assert img.shape == (24, 24, 3)
    assert np.all(np.isfinite(img))
    assert img.max() > 0.01  # something was lit


def test_traverse_update_revalidates():
    scene = mi.load_dict({"type": "scene", "g": {"type": "gooch", "id": "g", "specular": 0.5},
                          "s": {"type": "sphere", "bsdf": {"type": "ref", "id": "g"}}})
    bsdf = scene.shapes()[0].bsdf()
    params = mi.traverse(scene)
    for value in (5.0, 7.0):  # repeated updates reach the plugin
        params["g.shininess"] = value
        params.update()
        assert bsdf.params.shininess == value
    params["g.shininess"] = -5.0
    with pytest.raises(Exception, match="gooch: shininess"):
        params.update()
    assert bsdf.params.shininess == 7.0 and float(dr.slice(bsdf._jit.shininess, 0)) == 7.0
