"""Generate the procedural assets of the scenes in this folder.

Writes, next to this file:

* ``torus.obj`` — a torus (major radius 1, minor radius 0.35, 96 x 48 quads split into triangles),
  axis along +z, used by ``primitives.xml``;
* ``sphere.obj`` — a unit UV sphere (64 x 32), used by ``primitives.xml`` (a mesh rather than
  Mitsuba's analytic sphere so that ground-truth mesh lines see its edges);
* ``sky.exr`` — a 128 x 64 latitude-longitude environment map in Mitsuba's ``envmap``
  convention (+y up): a blue-to-white sky gradient, a dim brown ground and a broad warm sun
  lobe, used by ``bunny.xml``.

Run ``python scenes/generate.py``; the output is deterministic.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def torus_mesh(major: float = 1.0, minor: float = 0.35, n_major: int = 96, n_minor: int = 48):
    """Vertices (V, 3) and triangles (F, 3) of a torus around the z axis."""
    u = 2 * np.pi * np.arange(n_major) / n_major
    v = 2 * np.pi * np.arange(n_minor) / n_minor
    uu, vv = np.meshgrid(u, v, indexing="ij")
    ring = major + minor * np.cos(vv)
    verts = np.stack([ring * np.cos(uu), ring * np.sin(uu), minor * np.sin(vv)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    a = i * n_minor + j
    b = ((i + 1) % n_major) * n_minor + j
    c = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
    d = i * n_minor + (j + 1) % n_minor
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return verts, faces


def sphere_mesh(n_lon: int = 64, n_lat: int = 32):
    """Vertices and triangles of a unit UV sphere with single pole vertices."""
    lat = np.pi * np.arange(1, n_lat) / n_lat
    lon = 2 * np.pi * np.arange(n_lon) / n_lon
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    ring = np.stack([np.sin(la) * np.cos(lo), np.cos(la), np.sin(la) * np.sin(lo)], -1).reshape(-1, 3)
    verts = np.concatenate([[[0, 1, 0]], ring, [[0, -1, 0]]])
    top, bottom = 0, len(verts) - 1
    idx = lambda r, k: 1 + r * n_lon + k % n_lon  # noqa: E731
    faces = []
    for k in range(n_lon):
        faces.append([top, idx(0, k + 1), idx(0, k)])
        faces.append([bottom, idx(n_lat - 2, k), idx(n_lat - 2, k + 1)])
    for r in range(n_lat - 2):
        for k in range(n_lon):
            faces.append([idx(r, k), idx(r, k + 1), idx(r + 1, k + 1)])
            faces.append([idx(r, k), idx(r + 1, k + 1), idx(r + 1, k)])
    return verts, np.asarray(faces)


def write_obj(path: Path, verts: np.ndarray, faces: np.ndarray, comment: str) -> None:
    lines = [f"# {comment}"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def sky_envmap(width: int = 128, height: int = 64) -> np.ndarray:
    """(H, W, 3) linear radiance of a lat-long sky in Mitsuba's envmap parameterisation."""
    # Mitsuba envmap: u = phi / 2pi, v = theta / pi with theta from +y, d = (sin t sin p, cos t, -sin t cos p)
    v = (np.arange(height) + 0.5) / height
    u = (np.arange(width) + 0.5) / width
    theta, phi = np.meshgrid(np.pi * v, 2 * np.pi * u, indexing="ij")
    d = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], -1)
    up = d[..., 1:2]
    sky = np.array([0.35, 0.5, 0.8]) * (1 - up) + np.array([0.9, 0.95, 1.0]) * up
    ground = np.array([0.12, 0.1, 0.08])
    env = np.where(up > 0, sky, ground) * 0.6
    sun_dir = np.array([0.5, 0.75, 0.45])
    sun_dir /= np.linalg.norm(sun_dir)
    cosang = d @ sun_dir
    env = env + np.array([6.0, 5.2, 4.0]) * np.exp((cosang - 1.0) / 0.02)[..., None]
    return env.astype(np.float32)


def main() -> None:
    import sys

    sys.path.insert(0, str(HERE.parent))
    from npr_mi.data.exr import write_exr

    v, f = torus_mesh()
    write_obj(HERE / "torus.obj", v, f, "torus: major radius 1, minor radius 0.35 (scenes/generate.py)")
    v, f = sphere_mesh()
    write_obj(HERE / "sphere.obj", v, f, "unit UV sphere (scenes/generate.py)")
    write_exr(HERE / "sky.exr", {"": sky_envmap()})
    print("wrote torus.obj, sphere.obj, sky.exr")


if __name__ == "__main__":
    main()
