"""Light a field's surface receives from the rest of the field: ambient occlusion and one bounce.

At a point ``x`` with normal ``n`` the fit's shading model (:mod:`npr_mi.field.shading_model`)
adds two terms to the light the albedo multiplies:

``A(x) = (1/π) ∫_Ω V(x, ω) (n·ω) dω``, the cosine-weighted visibility of the ambient, and

``L_1(x) = (1/π) ∫_Ω L_o(x, ω) (n·ω) dω``, the irradiance (over π) from the field's own diffuse
radiance ``R = ρ D`` seen along ``ω`` (``D`` without this term: one bounce),

with ``V`` the transmittance out of the field's box and ``L_o = Σ_i T_i α_i R(q_i)`` the radiance
the march along ``ω`` accumulates.  Both come from one march per direction: ``K`` directions
distributed as ``n·ω / π`` over the hemisphere about ``n`` (:func:`cosine_directions`), so that
``A ≈ mean_k T_k`` and ``L_1 ≈ mean_k L_o,k``.  A flat unoccluded surface gets ``A = 1, L_1 = 0``.

The terms vary slowly over the surface, so they live on a lattice no finer than σ's and only its
points near the surface are marched (:func:`surface_shell`; a soft surface's samples lie in its
density, so a ray skips the shell it starts in, see :func:`gather`); points of open space keep
``A = 1``, ``L_1 = 0``, and the object's core takes the values of the nearest marched point
(:func:`extend_inward`).
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy import ndimage

from .grid import ray_box

#: Transmittance below which a gathering ray stops (what lies behind adds < 1 % of it).
T_STOP = 0.01
#: A segment of opacity below this is open space: the density a gathering ray crosses before
#: its first such segment is the shell of the point it starts from, not an occluder.
A_OPEN = 0.1
#: ... but a ray still in density after this many steps is occluded (a point deep inside).
OWN_SHELL_STEPS = 3


def cosine_directions(count: int) -> np.ndarray:
    """``count`` unit directions about +z whose density is ``cos θ / π`` (a Fibonacci spiral
    on the unit disk, lifted to the hemisphere), as a (count, 3) float64 array."""
    count = int(count)
    if count < 1:
        raise ValueError(f"count: must be >= 1, got {count}")
    i = np.arange(count) + 0.5
    r = np.sqrt(i / count)
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    x, y = r * np.cos(phi), r * np.sin(phi)
    return np.stack([x, y, np.sqrt(np.clip(1.0 - r * r, 0.0, 1.0))], axis=-1)


def surface_shell(alpha: np.ndarray, outside: int = 4, inside: int = 2,
                  threshold: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """The lattice points a shading lookup near the surface of the (Z, Y, X) per-voxel opacity
    ``alpha`` can reach: up to ``outside`` voxels out of the object (``alpha > threshold``; a
    lookup sits 1.5 voxels out, its trilinear stencil one further) and ``inside`` voxels into
    it (a soft surface's samples lie there); and the points deeper inside.

    Returns
    -------
    shell : (Z, Y, X) bool
    core : (Z, Y, X) bool
        The object (with the cavities it encloses) more than ``inside`` voxels from its surface.
    """
    if np.ndim(alpha) != 3:
        raise ValueError(f"alpha: expected a (Z, Y, X) grid, got shape {np.shape(alpha)}")
    outside, inside = int(outside), int(inside)
    if outside < 1 or inside < 1:
        raise ValueError(f"outside, inside: must be >= 1, got {outside}, {inside}")
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold: must lie in (0, 1), got {threshold}")
    solid = np.asarray(alpha) > float(threshold)
    # a cavity inside the object (its density is unconstrained there) counts as the object
    free, _ = ndimage.label(~solid)
    border = np.unique(np.concatenate([free[[0, -1]].ravel(), free[:, [0, -1]].ravel(), free[..., [0, -1]].ravel()]))
    solid = ~np.isin(free, border[border > 0])
    ball = ndimage.generate_binary_structure(3, 2)  # 18-neighbours: ≥ 0.8 voxel a step in any direction
    near = ndimage.binary_dilation(solid, ball, iterations=outside)
    core = ndimage.binary_erosion(solid, ball, iterations=inside, border_value=1)
    return near & ~core, core


def extend_inward(values: np.ndarray, solid: np.ndarray) -> np.ndarray:
    """``values`` (Z, Y, X[, C]) with every ``solid`` point given the value of its nearest point
    that is not: the core of an object takes the light of its shell, so that no lookup that
    reaches into it reads a value nobody marched."""
    if not solid.any() or solid.all():
        return values
    _, idx = ndimage.distance_transform_edt(solid, return_indices=True)
    out = values[tuple(idx)]
    return np.where(solid.reshape(solid.shape + (1,) * (values.ndim - 3)), out, values)


def gather(field, p, omega, step, radiance=None):
    """March from world points ``p`` along unit directions ``omega`` through ``field``'s σ.

    Starts one ``step`` out (the shadow rays' convention), skips the density of the start
    point's own shell (until the first open segment, :data:`A_OPEN`, at most
    :data:`OWN_SHELL_STEPS` steps) and stops at the box or once the transmittance drops below
    :data:`T_STOP`.

    Parameters
    ----------
    field : Field
    p : mi.Point3f
    omega : mi.Vector3f
    step : float
        Segment length (world units).
    radiance : mi.Texture3f or None
        Three-channel texture over the field's box of the radiance ``R`` a segment emits
        toward the ray; ``None`` gathers the transmittance only.

    Returns
    -------
    T : mi.Float
        Transmittance to the box (``0`` once below :data:`T_STOP`).
    L : mi.Color3f
        ``Σ_i T_i α_i R(q_i)`` (zero without ``radiance``).
    """
    _, t1, _ = ray_box(field.bbox_min, field.bbox_max, p, omega)
    h = dr.opaque(mi.Float, float(step))
    t_own = h * OWN_SHELL_STEPS

    def cond(t, T, L, free):
        return (t < t1) & (T >= T_STOP)

    def body(t, T, L, free):
        q = p + omega * t
        active = cond(t, T, L, free)
        a = 1.0 - dr.exp(-dr.minimum(field.eval_sigma(q, active) * h, 80.0))
        # the density a ray leaves before it first reaches open space is the point's own shell
        free = free | (a < A_OPEN) | (t > t_own)
        a = dr.select(free, a, 0.0)
        if radiance is not None:
            R = radiance.eval(field.to_local(q), active=active)
            L = L + T * a * mi.Color3f(R[0], R[1], R[2])
        return t + h, T * (1.0 - a), L, free

    t, T, L, _ = dr.while_loop((mi.Float(h), mi.Float(1.0), mi.Color3f(0.0), mi.Bool(False)), cond, body,
                               labels=("t", "T", "L", "free"), label="npr_mi.transport.gather")
    return dr.select(T >= T_STOP, T, 0.0), L


def ambient_transport(field, p, n, step, count: int = 32, radiance=None):
    """Cosine-weighted visibility ``A`` and one-bounce light ``L_1`` at points ``p`` with unit
    normals ``n`` (see the module docstring), from ``count`` directions per point.

    Returns
    -------
    A : mi.Float
    L1 : mi.Color3f
        Zero without ``radiance``.
    """
    frame = mi.Frame3f(n)
    A = mi.Float(0.0)
    L1 = mi.Color3f(0.0)
    dirs = cosine_directions(count)
    for w in dirs:  # one kernel for every direction: the direction is opaque
        local = mi.Vector3f(*(dr.opaque(mi.Float, float(c)) for c in w))
        T, L = gather(field, p, frame.to_world(local), step, radiance)
        A += T
        L1 += L
        dr.eval(A, L1)
    return A * (1.0 / len(dirs)), L1 * (1.0 / len(dirs))
