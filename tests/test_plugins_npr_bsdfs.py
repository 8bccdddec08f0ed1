"""The NPR BSDF plugins: XML loading with every parameter, errors, Mitsuba's stock integrators."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.data.cameras import Camera, look_at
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


def _checker(uv, c0, c1):
    """Mitsuba's checkerboard texture: c0 where both fractional uv halves agree, else c1."""
    m = (uv - np.floor(uv)) > 0.5
    return np.where(m[:, 0] == m[:, 1], c0, c1)


def hand_weight(kind, wo, wi, uv):
    """The value of each style for N = z, L = wo, V = wi and the parameters of ALL_PARAMS, in numpy.

    Written from the formulas with the literal numbers of the XML above (checkerboard
    defaults: color0 = 0.4, color1 = 0.2).  Also returns the samples within 1e-4 of a
    discontinuity (toon band edges, the spot threshold), where float32 may go either way.
    """
    ndl = wo[:, 2:3]
    ndv = wi[:, 2:3]
    h = wo + wi
    h = h / np.linalg.norm(h, axis=1, keepdims=True)
    ndh = np.clip(h[:, 2:3], 0.0, 1.0)
    edge = np.zeros(len(wo), bool)
    if kind == "blinn_phong":
        kd = np.array([0.8, 0.3, 0.2])
        w = kd * (0.2 + np.maximum(ndl, 0)) + 0.4 * ndh ** 1000 * (1 - 0.3)
    elif kind == "specular_only":
        w = np.repeat(0.8 * ndh ** 12 * (1 - 0.1), 3, 1)
    elif kind == "gooch":
        kd = _checker(uv, 0.4, 0.2)[:, None]
        t = (1 + ndl) / 2
        warm = np.array([0.3, 0.3, 0.0]) + 0.5 * kd
        cool = np.array([0.0, 0.0, 0.45]) + 0.2 * kd
        w = t * warm + (1 - t) * cool + 0.3 * ndh ** 40 * (1 - 0.5)
    else:
        kd = np.array([0.9, 0.4, 0.1])
        # the roughness is a scalar lookup (Texture.eval_1), which in Mitsuba 3.9's checkerboard
        # returns color1 where the colour lookup (eval) returns color0
        r = _checker(uv, 0.5, 0.0)[:, None]
        level = np.where(ndl >= 0.5, 1.0, np.where(ndl >= 0.0, 0.5, 0.1))
        lobe = (1 - r) * ndh ** 50
        w = kd * level + 0.5 * (1 - ndv) ** 3 + np.where(lobe >= 0.4, 0.6, 0.0)
        edge = (np.min(np.abs(ndl - np.array([0.0, 0.5])), 1) < 1e-4) | (np.abs(lobe[:, 0] - 0.4) < 1e-4)
    return w, edge


@pytest.mark.parametrize("kind", sorted(ALL_PARAMS))
def test_bsdf_weight_is_the_hand_computed_style(kind):
    """sample weight = the style's value (computed by hand), eval = weight·cosθ/π, pdf cosine-weighted."""
    rng = np.random.default_rng(5)
    b = load_bsdf(kind, ALL_PARAMS[kind])
    ctx = mi.BSDFContext()
    si, wi = _si(256, rng)
    bs, w = b.sample(ctx, si, mi.Float(0.3), mi.Point2f(*rng.uniform(0, 1, (2, 256)).astype(np.float32)))
    val, pdf = b.eval_pdf(ctx, si, bs.wo)
    wo = np.array(bs.wo).T.astype(np.float64)
    ok = np.array(bs.pdf) > 0
    assert ok.mean() > 0.9
    np.testing.assert_allclose(np.array(bs.pdf)[ok], wo[ok, 2] / np.pi, rtol=1e-4)  # cosine-weighted
    np.testing.assert_allclose(np.array(pdf)[ok], np.array(bs.pdf)[ok], rtol=1e-4)
    ref, edge = hand_weight(kind, wo, wi, np.array(si.uv).T.astype(np.float64))
    sel = ok & ~edge
    assert sel.sum() > 200
    np.testing.assert_allclose(np.array(w).T[sel], ref[sel], rtol=1e-4, atol=2e-6)
    np.testing.assert_allclose(np.array(val).T[sel], (ref * wo[:, 2:3] / np.pi)[sel], rtol=2e-4, atol=1e-6)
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


#: Relative pixel error of the stock renders against the hand reference (measured: median <= 0.0039,
#: max 0.10 where a highlight changes within a pixel).
STOCK_MEDIAN_REL, STOCK_MAX_REL = 0.005, 0.12
STOCK_CAM = Camera(look_at((0.0, 1.0, 4.0)), 24, 24, np.radians(40))
KD = np.array([0.8, 0.3, 0.2])


def hand_direct(kind, cam, sub=8):
    """Pixel means of direct lighting of the unit sphere by a point light (2, 3, 3), intensity 20.

    For a BSDF whose value is ρ·cosθ/π, the stock integrators see L = ρ(N, L, V)·(N·L)/π·I/d²
    (no other surface, no emitter in view).  ρ of each style at its defaults, by hand: Blinn-Phong
    k_a = 0.1, k_s = 0.5, α = 32; specular k_s = 1, α = 32; Gooch 1998 b = y = 0.4, α = 0.2,
    β = 0.6; toon levels 0.1 / 1 split at L·N = 0.4.  Averaged over sub × sub positions per pixel;
    also returns the pixels fully on the sphere and away from the toon band edge.
    """
    h, w = cam.height, cam.width
    ys, xs = np.meshgrid((np.arange(h * sub) + 0.5) / sub, (np.arange(w * sub) + 0.5) / sub, indexing="ij")
    d = cam.pixel_directions(np.stack([xs, ys], -1))
    o = cam.origin
    b = d @ o
    disc = b * b - (o @ o - 1.0)
    hit = disc > 0
    p = o + (-b - np.sqrt(np.maximum(disc, 0)))[..., None] * d
    n, v = p, -d
    to_l = np.array([2.0, 3.0, 3.0]) - p
    r2 = np.sum(to_l * to_l, -1, keepdims=True)
    l = to_l / np.sqrt(r2)
    hv = (l + v) / np.linalg.norm(l + v, axis=-1, keepdims=True)
    ndl = np.sum(n * l, -1, keepdims=True)
    ndh = np.clip(np.sum(n * hv, -1, keepdims=True), 0, 1)
    rho = {"blinn_phong": KD * (0.1 + np.maximum(ndl, 0)) + 0.5 * ndh ** 32,
           "specular_only": np.repeat(ndh ** 32, 3, -1),
           "gooch": (1 + ndl) / 2 * (np.array([0.4, 0.4, 0.0]) + 0.6 * KD)
           + (1 - ndl) / 2 * (np.array([0.0, 0.0, 0.4]) + 0.2 * KD),
           "toon": KD * np.where(ndl >= 0.4, 1.0, 0.1)}[kind]
    radiance = np.where(hit[..., None] & (ndl > 0), rho * ndl / np.pi * 20.0 / r2, 0.0)
    mean = radiance.reshape(h, sub, w, sub, 3).mean(axis=(1, 3))
    full = hit.reshape(h, sub, w, sub).all(axis=(1, 3))
    edge = (np.abs(ndl[..., 0] - 0.4) < 0.05).reshape(h, sub, w, sub).any(axis=(1, 3))
    lit = (ndl[..., 0] > 0.02).reshape(h, sub, w, sub).all(axis=(1, 3))
    empty = ~hit.reshape(h, sub, w, sub).any(axis=(1, 3))
    if kind != "toon":
        edge[:] = False
    return mean, full & lit & ~edge, empty


@pytest.mark.parametrize("integrator", ["direct", "path"])
@pytest.mark.parametrize("kind", sorted(ALL_PARAMS))
def test_stock_integrators_match_the_hand_computed_direct_light(kind, integrator):
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": integrator},
        "s": {"type": "sphere", "bsdf": {"type": kind, "albedo": {"type": "rgb", "value": KD.tolist()}}},
        "l": {"type": "point", "position": [2.0, 3.0, 3.0], "intensity": {"type": "rgb", "value": [20.0] * 3}},
        "sensor": STOCK_CAM.sensor_dict(spp=256, pixel_format="rgb"),
    })
    img = np.array(mi.render(scene, seed=3))
    ref, sel, empty = hand_direct(kind, STOCK_CAM)
    assert sel.sum() > 100
    err = np.abs(img[sel] - ref[sel]) / np.maximum(ref[sel], 0.02)
    # Monte Carlo pixel sampling against an 8 × 8 grid of the same pixel
    assert np.median(err) < STOCK_MEDIAN_REL and err.max() < STOCK_MAX_REL, (np.median(err), err.max())
    assert np.all(img[empty] == 0)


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
