"""Ambient occlusion and one-bounce light of a field (npr_mi.field.transport and the shading model)."""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from npr_mi.field.grid import Field
from npr_mi.field.shading_model import ShadingModel
from npr_mi.field.transport import ambient_transport, cosine_directions, extend_inward, surface_shell

RES = 48
GAP = 0.25  # half the distance between the plates
HALF = 0.7  # half their side


def _plates(sigma=400.0, gap=GAP):
    """Two opaque square plates, parallel to z = 0, their inner faces at z = ±gap."""
    c = -1.0 + (np.arange(RES) + 0.5) * (2.0 / RES)
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    inside = (np.abs(z) > gap) & (np.abs(z) < gap + 0.2) & (np.abs(x) < HALF) & (np.abs(y) < HALF)
    return np.where(inside, sigma, 0.0).astype(np.float32)


def _corner_view_factor(a, b, c):
    """View factor from a point to a parallel a × b rectangle at distance c above one of its corners."""
    A, B = a / c, b / c
    sa, sb = math.sqrt(1 + A * A), math.sqrt(1 + B * B)
    return (A / sa * math.atan(B / sa) + B / sb * math.atan(A / sb)) / (2 * math.pi)


def _point(p, n):
    return mi.Point3f(*(mi.Float([v]) for v in p)), mi.Vector3f(*(mi.Float([v]) for v in n))


def test_cosine_directions_are_unit_and_cosine_distributed():
    d = cosine_directions(64)
    assert d.shape == (64, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    assert np.all(d[:, 2] > 0)
    assert abs(d[:, 2].mean() - 2 / 3) < 2e-3  # E[cos θ] under cos θ / π
    assert abs(d[:, 0].mean()) < 0.02 and abs(d[:, 1].mean()) < 0.02
    with pytest.raises(ValueError, match="count"):
        cosine_directions(0)


def test_occlusion_between_plates_is_the_analytic_view_factor():
    f = Field([-1] * 3, [1] * 3, _plates())
    # on the mid-plane, looking at the upper plate: visibility = 1 − view factor of the plate
    p, n = _point((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    radiance = mi.Texture3f(mi.TensorXf(np.full((4, 4, 4, 3), 0.3, np.float32)))
    A, L1 = ambient_transport(f, p, n, 2.0 / RES, count=256, radiance=radiance)
    F = 4 * _corner_view_factor(HALF, HALF, GAP)
    assert abs(A[0] - (1 - F)) < 0.03, (A[0], 1 - F)
    # the plate sends its radiance back: L1 = 0.3 F (opaque, uniform)
    assert abs(L1[0][0] - 0.3 * F) < 0.01, (L1[0][0], 0.3 * F)
    # above the upper plate everything is open: full visibility, no bounce
    p, n = _point((0.0, 0.0, 0.5), (0.0, 0.0, 1.0))
    A, L1 = ambient_transport(f, p, n, 2.0 / RES, count=64, radiance=radiance)
    assert A[0] == pytest.approx(1.0, abs=1e-6) and L1[0][0] == pytest.approx(0.0, abs=1e-6)


def test_shell_core_and_fill():
    c = -1.0 + (np.arange(32) + 0.5) * (2.0 / 32)
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    alpha = (r < 0.5).astype(np.float32)
    shell, core = surface_shell(alpha, outside=4, inside=2)
    assert not (shell & core).any()
    assert shell[np.abs(r - 0.5) < 2.0 / 32].all()          # the surface's points, both sides
    assert shell[(r > 0.5) & (r < 0.5 + 3 * 2.0 / 32)].all() and not shell[r > 0.85].any()
    assert core[r < 0.5 - 3 * 2.0 / 32].all() and not core[r > 0.5 - 2.0 / 32].any()
    # a cavity inside the object is the object's
    hollow = alpha * (r > 0.2)
    assert surface_shell(hollow)[1][r < 0.1].all()
    # the core takes the value of the nearest shell point
    v = np.where(shell, r, -1.0)
    ext = extend_inward(v, core)
    assert (ext[~core] == v[~core]).all()
    assert np.all((ext[core] > 0.5 - 3.5 * 2.0 / 32) & (ext[core] < 0.5))
    with pytest.raises(ValueError, match="alpha"):
        surface_shell(alpha[0])
    with pytest.raises(ValueError, match="outside"):
        surface_shell(alpha, outside=0)


def _model(sigma, ao=True, bounce=True):
    R = sigma.shape[0]
    f = Field([-1] * 3, [1] * 3, sigma, albedo=np.full((R, R, R, 3), 0.5, np.float32))
    m = ShadingModel(f, [{"type": "directional", "direction": [0, 0, -1], "irradiance": [3, 3, 3]},
                         {"type": "constant", "radiance": [0.25] * 3}])
    m.set_params({"sigma": mi.TensorXf(sigma[..., None]),
                  "albedo": mi.TensorXf(np.full((R, R, R, 3), 0.5, np.float32))})
    m.ambient_occlusion, m.interreflection = ao, bounce
    m.refresh_shadows(RES)
    return m


def test_the_model_darkens_the_ambient_in_a_gap_and_adds_the_bounce():
    sigma = _plates()
    plain, ao, both = _model(sigma, False, False), _model(sigma, True, False), _model(sigma, True, True)
    assert set(plain.shadow) == {0} and set(ao.shadow) == {0, "ao"} and set(both.shadow) == {0, "ao", "indirect"}
    h = 2.0 / RES
    # the upper face of the lower plate (in the gap, lit by the ambient only: the upper plate
    # shadows the sun) and the top of the upper plate (open sky)
    gap_p, gap_n = _point((0.0, 0.0, -GAP + 0.25 * h), (0.0, 0.0, 1.0))
    top_p, top_n = _point((0.0, 0.0, GAP + 0.2 - 0.25 * h), (0.0, 0.0, 1.0))
    D = {k: (np.array(m.diffuse_light(gap_p, gap_n))[0, 0], np.array(m.diffuse_light(top_p, top_n))[0, 0])
         for k, m in (("plain", plain), ("ao", ao), ("both", both))}
    # the lookup sits 1.5 voxels above the sample
    F = 4 * _corner_view_factor(HALF, HALF, 2 * GAP - 1.75 * h)
    # the gap: the ambient the plates leave (1 − F of it), then the underside of the upper
    # plate's ambient-lit radiance ρ L_a (itself occluded by the lower plate) sent back
    assert D["plain"][0] == pytest.approx(0.25, abs=0.01)
    assert D["ao"][0] == pytest.approx(0.25 * (1 - F), abs=0.012), (D["ao"][0], 0.25 * (1 - F))
    assert D["ao"][0] < D["both"][0] < D["ao"][0] + 0.5 * 0.25 * F + 0.02
    # the open top: the sun and the whole ambient, no bounce
    for k in ("plain", "ao", "both"):
        assert D[k][1] == pytest.approx(3 / math.pi + 0.25, abs=0.02), (k, D[k][1])


@pytest.mark.parametrize("s", [0.0, 1e-30, 1e8])
def test_transport_stays_finite_for_extreme_densities(s):
    m = _model(_plates(sigma=s))
    for key in ("ao", "indirect"):
        v = np.array(m.shadow[key].tensor())
        assert np.isfinite(v).all() and v.min() >= 0.0, key
    assert np.array(m.shadow["ao"].tensor()).max() <= 1.0 + 1e-6


def test_refresh_without_transport_keeps_the_last_grids():
    m = _model(_plates())
    ao, ind = m.shadow["ao"], m.shadow["indirect"]
    m.refresh_shadows(RES, transport=False)  # a mid-stage refresh: the shadows only
    assert m.shadow["ao"] is ao and m.shadow["indirect"] is ind and 0 in m.shadow
    m.refresh_shadows(RES)
    assert m.shadow["ao"] is not ao


def test_a_fit_with_the_terms_carries_them_to_its_renders():
    from helpers import sphere_fit_data

    from npr_mi.fit import fit_field
    from npr_mi.fit.config import preset

    data, _ = sphere_fit_data(0.6, views=4, res=16)
    cfg = preset("fast", resolutions=(16,), iterations=(12,), batch_rays=512,
                 ambient_occlusion=True, interreflection=True, transport_directions=8)
    res = fit_field(data, cfg, seed=0)
    assert res.field.meta["fit_config"]["interreflection"] is True
    model = ShadingModel.from_field(res.field)
    assert model.interreflection and model.transport_directions == 8
    assert {"ao", "indirect"} <= set(model.shadow) and model.transport_points > 0
    ao = np.array(model.shadow["ao"].tensor())
    assert np.isfinite(ao).all() and 0.0 <= ao.min() and ao.max() <= 1.0 + 1e-6
    # a convex ball occludes little of its own ambient near its surface and sends itself little
    # light (a coarse fit's pits some)
    ind = np.array(model.shadow["indirect"].tensor())[..., 0]
    assert np.median(ind[ind > 0]) < 0.03 and np.median(ao) > 0.9
    with pytest.raises(ValueError, match="transport_res"):
        preset("default", transport_res=1)


def test_a_ray_skips_the_shell_it_starts_in():
    # a slab below z = 0 whose density ramps up over three voxels, as a fitted surface's
    c = -1.0 + (np.arange(RES) + 0.5) * (2.0 / RES)
    z = np.meshgrid(c, c, c, indexing="ij")[0]
    h = 2.0 / RES
    sigma = (1.4 / h * np.clip(-z / (3 * h) + 0.5, 0.0, 1.0) * (z > -0.8)).astype(np.float32)
    f = Field([-1] * 3, [1] * 3, sigma)
    # a sample in the ramp (α of a voxel there ≈ 0.5) facing the open half-space: nothing
    # occludes it but its own shell, which must not count
    p, n = _point((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    A, _ = ambient_transport(f, p, n, h, count=32)
    assert A[0] > 0.9, A[0]  # measured 0.94; counted, the shell would leave 0.59
    # deep inside, the skip ends and the slab occludes
    p, n = _point((0.0, 0.0, -0.4), (0.0, 0.0, 1.0))
    A, _ = ambient_transport(f, p, n, h, count=32)
    assert A[0] < 0.01, A[0]
