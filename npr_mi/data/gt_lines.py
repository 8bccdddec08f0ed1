"""Ground-truth line drawings of the meshes of a Mitsuba scene.

For a camera, three kinds of feature edges of every triangle mesh are found
and drawn as 1-pixel maps:

silhouette
    an edge shared by a face whose front side faces the camera *position* and
    a face whose back side does (``sign(n · (o − p))`` differs), i.e. the
    perspective contour generator, not the one of the view direction;
crease
    an edge whose adjacent face normals make an angle above ``crease_deg``
    (and edges shared by more than two faces), and the lines where separate
    parts pass through or stand on each other with their faces at such an
    angle (:func:`intersection_lines`: no edge of either mesh, but a crease of
    the surface one sees);
border
    an edge with a single adjacent face.

Analytic ``sphere`` shapes contribute their exact contour (the circle where
the tangent cone from the camera touches the sphere) to the silhouette map;
other analytic shapes occlude lines but draw none.

Visibility is decided by ray casting in the Mitsuba scene itself: each
candidate edge is sampled densely in screen space (``samples_per_pixel``
samples per pixel of projected length at least), and a sample is visible when
the segment from the camera to it is free of surfaces up to
``t − (rel_tol · t + abs_tol)``, ``t`` being its distance.  Testing only the
part *before* the sample makes the grazing rays of silhouettes robust: such a
ray may hit the surface at the sample or slip past it, and both count.

Rasterisation is that of a thin 8-connected line (as Bresenham's): every
pixel column (x-major edges) or row (y-major edges) touched by the projected
edge holds one pixel, the one that contains the line at the column's centre.
A pixel is on when any visibility sample of its column is visible.  Where
line types meet, a pixel belongs to one map only, by the priority
silhouette > border > crease.

Meshes are welded by position first (OBJ loading splits vertices at seams and
normal discontinuities); the positions are the world-space ones Mitsuba keeps
in the mesh buffers (``to_world`` already applied).  The per-mesh adjacency is
cached by content, so repeated views of a scene only pay the per-view work.
"""
from __future__ import annotations

import hashlib
import math
import warnings
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

__all__ = ["MeshEdges", "edge_adjacency", "intersection_lines", "mesh_lines", "LINE_TYPES"]

#: The line maps returned by :func:`mesh_lines`, in priority order.
LINE_TYPES = ("silhouette", "border", "crease")

_CACHE: "OrderedDict[bytes, MeshEdges]" = OrderedDict()
_CACHE_SIZE = 16


@dataclass(frozen=True)
class MeshEdges:
    """Edge adjacency of a welded triangle mesh.

    Attributes
    ----------
    vertices : (V, 3) float64
        Welded vertex positions.
    edges : (E, 2) int64
        Vertex indices of each undirected edge.
    face0, face1 : (E,) int64
        The (first two) faces on each edge; ``face1 == -1`` on borders.
    flip1 : (E,) bool
        Whether ``face1`` winds the wrong way round relative to ``face0``
        (inconsistently oriented mesh); its normal is then negated for the
        silhouette and crease tests.
    face_count : (E,) int64
        Number of faces sharing each edge.
    face_normals : (F, 3) float64
        Unit face normals (zero for zero-area faces).
    cos_dihedral : (E,) float64
        Cosine of the angle between the (orientation-corrected) normals of
        the two faces; 1 on borders and where a normal is undefined.
    planes : (E, 2, 4) float64
        The planes ``(n, -n · p)`` of the two faces on each edge (the second
        orientation-corrected, zero on borders), so that a point ``o`` sees
        the front of face ``i`` when ``planes[:, i, :3] @ o + planes[:, i, 3] > 0``.
    two_faced : (E,) bool
        Edges with two faces of non-zero area: the candidates for silhouettes.
    """

    vertices: np.ndarray
    edges: np.ndarray
    face0: np.ndarray
    face1: np.ndarray
    flip1: np.ndarray
    face_count: np.ndarray
    face_normals: np.ndarray
    cos_dihedral: np.ndarray
    planes: np.ndarray
    two_faced: np.ndarray


def edge_adjacency(vertices, faces, weld_tol: float = 1e-6) -> MeshEdges:
    """Weld a triangle mesh by position and build its edge adjacency.

    Parameters
    ----------
    vertices : (V, 3) array_like of float
        Vertex positions.
    faces : (F, 3) array_like of int
        Triangle vertex indices.
    weld_tol : float, optional
        Vertices closer than ``weld_tol`` times the bounding-box diagonal
        (quantised on that grid) are merged.  Default 1e-6.

    Returns
    -------
    MeshEdges
        The welded mesh's edges and faces.  Faces that collapse after
        welding (repeated vertex) are dropped.

    Raises
    ------
    ValueError
        On badly shaped arrays or out-of-range indices.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices: expected shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces: expected shape (F, 3), got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces: expected integer indices, got dtype {f.dtype}")
    f = f.astype(np.int64)
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"faces: indices must lie in [0, {len(v)}), got [{f.min()}, {f.max()}]")
    if not weld_tol >= 0:
        raise ValueError(f"weld_tol: must be >= 0, got {weld_tol}")

    v, f = _weld(v, f, weld_tol)
    nf, nv = len(f), len(v)

    # --- face normals ------------------------------------------------------
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(p1 - p0, p2 - p0)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)

    # --- undirected edges from half-edges --------------------------------
    he = f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)            # (3F, 2) directed
    he_face = np.repeat(np.arange(nf, dtype=np.int64), 3)
    lo, hi = he.min(1), he.max(1)
    key = lo * max(nv, 1) + hi
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]]) if len(ks) else np.zeros(0, np.int64)
    count = np.diff(np.r_[start, len(ks)])
    h0 = order[start]
    two = count >= 2
    h1 = np.where(two, order[np.minimum(start + 1, len(ks) - 1)], -1) if len(ks) else start
    edges = np.stack([lo[h0], hi[h0]], axis=1)
    face0 = he_face[h0]
    face1 = np.where(two, he_face[h1], -1)
    # consistent orientation: the two faces traverse the edge in opposite directions
    fwd0 = he[h0, 0] == lo[h0]
    fwd1 = np.where(two, he[h1, 0] == lo[h1], False)
    flip1 = two & (fwd0 == fwd1)

    n0 = n[face0]
    n1 = np.where(two[:, None], n[np.maximum(face1, 0)], 0.0)
    n1 = np.where(flip1[:, None], -n1, n1)
    valid = two & (np.abs(n0).sum(1) > 0) & (np.abs(n1).sum(1) > 0)
    cos_d = np.where(valid, np.clip(np.einsum("ij,ij->i", n0, n1), -1.0, 1.0), 1.0)
    # a point on the edge lies on both planes: exact side tests for the silhouette
    va = v[edges[:, 0]]
    n1v = np.where(valid[:, None], n1, 0.0)
    planes = np.stack([np.concatenate([n0, -np.einsum("ij,ij->i", n0, va)[:, None]], 1),
                       np.concatenate([n1v, -np.einsum("ij,ij->i", n1v, va)[:, None]], 1)], axis=1)
    return MeshEdges(v, edges, face0, face1, flip1, count.astype(np.int64), n, cos_d, planes, valid)


def _weld(v: np.ndarray, f: np.ndarray, weld_tol: float):
    """Merge vertices by position quantised on ``weld_tol`` times the bounding-box diagonal; drop
    the faces that collapse.  ``v`` (V, 3) float64, ``f`` (F, 3) int64, both validated."""
    if len(v):
        diag = float(np.linalg.norm(v.max(0) - v.min(0)))
        step = weld_tol * diag
        q = np.round(v / step).astype(np.int64) if step > 0 else v
        _, first, inverse = np.unique(q, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
        v = v[first]
        f = inverse[f]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    return v, f[keep]


def _content_key(arrays, *numbers) -> bytes:
    """A digest of the bytes of ``arrays`` and of ``numbers``: the key of the caches below."""
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        h.update(np.ascontiguousarray(a).view(np.uint8))
    for x in numbers:
        h.update(np.float64(x).tobytes())
    return h.digest()


def _cached(cache: OrderedDict, key: bytes, make):
    """``cache[key]``, made by ``make()`` when missing; the cache keeps its last :data:`_CACHE_SIZE`."""
    hit = cache.get(key)
    if hit is None:
        hit = cache[key] = make()
        while len(cache) > _CACHE_SIZE:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return hit


def _cached_adjacency(v: np.ndarray, f: np.ndarray, weld_tol: float) -> MeshEdges:
    return _cached(_CACHE, _content_key((v, f), weld_tol), lambda: edge_adjacency(v, f, weld_tol))


# ---------------------------------------------------------------------------
# intersection lines (view-independent)
# ---------------------------------------------------------------------------
_ISECT_CACHE: "OrderedDict[bytes, tuple]" = OrderedDict()


def intersection_lines(meshes, crease_deg: float = 30.0, weld_tol: float = 1e-6):
    """Segments where separate parts of the meshes pass through or meet each other at a crease.

    Two surfaces that interpenetrate (a torus sunk into a box) or touch along a line (a stud
    standing on a plate) meet along a curve that is no edge of either mesh, yet the visible
    surface bends there as across a crease.  This finds those curves: for every pair of
    triangles of *different* connected parts (welded, over all meshes), the segment their
    planes and interiors share, kept where their normals make an angle above ``crease_deg``.
    Coplanar pairs (faces resting on each other) have no such line and are skipped.

    Parameters
    ----------
    meshes : list of (vertices (V, 3), faces (F, 3))
        World-space triangle meshes.
    crease_deg : float
        Angle between the two faces' normals (as wound) above which the line is a crease.
    weld_tol : float
        Welding tolerance of the parts, as in :func:`edge_adjacency`.

    Returns
    -------
    (pa, pb) : (N, 3) float64 arrays
        End points of the crease segments (N may be 0).
    """
    key = _content_key([a for mesh in meshes for a in mesh], weld_tol, crease_deg)
    return _cached(_ISECT_CACHE, key, lambda: _intersection_lines(meshes, crease_deg, weld_tol))


def _intersection_lines(meshes, crease_deg: float, weld_tol: float):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    tris, part = [], []
    n_parts = 0
    for v, f in meshes:
        v, f = _weld(np.asarray(v, np.float64), np.asarray(f, np.int64), weld_tol)
        if not len(f):
            continue
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]]])
        g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(v), len(v)))
        k, label = connected_components(g, directed=False)
        tris.append(v[f])
        part.append(label[f[:, 0]] + n_parts)
        n_parts += k
    empty = (np.zeros((0, 3)), np.zeros((0, 3)))
    if n_parts < 2:
        return empty
    T = np.concatenate(tris)                               # (F, 3 vertices, 3)
    P = np.concatenate(part)
    lo, hi = T.min(1), T.max(1)
    scale = float(np.linalg.norm(hi.max(0) - lo.min(0)))
    eps = 1e-7 * scale
    # parts whose boxes overlap another part's box: only their triangles can meet
    plo = np.full((n_parts, 3), np.inf)
    phi = np.full((n_parts, 3), -np.inf)
    np.minimum.at(plo, P, lo)
    np.maximum.at(phi, P, hi)
    ids = np.arange(n_parts)
    qa, qb = _candidate_pairs(ids, plo, phi, ids, eps)
    # triangles inside the union of the boxes of the parts they may meet
    near = np.zeros(len(T), bool)
    by_part = np.argsort(P, kind="stable")
    bounds = np.searchsorted(P[by_part], np.arange(n_parts + 1))
    mine, theirs = np.concatenate([qa, qb]), np.concatenate([qb, qa])
    order = np.argsort(mine, kind="stable")
    mine, theirs = mine[order], theirs[order]
    heads, starts = np.unique(mine, return_index=True)
    for a, start, end in zip(heads, starts, np.r_[starts[1:], len(mine)]):
        others = theirs[start:end]
        sel = by_part[bounds[a]:bounds[a + 1]]
        hit = np.any(np.all((lo[sel, None, :] <= phi[None, others, :] + eps)
                            & (plo[None, others, :] <= hi[sel, None, :] + eps), -1), 1)
        near[sel[hit]] = True
    idx = np.flatnonzero(near)
    if len(idx) < 2:
        return empty
    a, b = _candidate_pairs(idx, lo, hi, P, eps)
    if not len(a):
        return empty
    na = np.cross(T[a, 1] - T[a, 0], T[a, 2] - T[a, 0])
    nb = np.cross(T[b, 1] - T[b, 0], T[b, 2] - T[b, 0])
    la, lb = np.linalg.norm(na, axis=1), np.linalg.norm(nb, axis=1)
    ok = (la > 0) & (lb > 0)
    na = na / np.maximum(la, 1e-300)[:, None]
    nb = nb / np.maximum(lb, 1e-300)[:, None]
    cos_n = np.einsum("ij,ij->i", na, nb)
    ok &= cos_n < math.cos(math.radians(float(crease_deg)))
    a, b, na, nb = a[ok], b[ok], na[ok], nb[ok]
    direction = np.cross(na, nb)
    direction /= np.maximum(np.linalg.norm(direction, axis=1), 1e-300)[:, None]
    ta, pa0, pa1, va = _plane_section(T[a], nb, np.einsum("ij,ij->i", nb, T[b, 0]), direction, eps)
    tb, pb0, pb1, vb = _plane_section(T[b], na, np.einsum("ij,ij->i", na, T[a, 0]), direction, eps)
    # the shared part of the two sections along the line of the two planes
    start = np.where((ta[:, 0] >= tb[:, 0])[:, None], pa0, pb0)
    end = np.where((ta[:, 1] <= tb[:, 1])[:, None], pa1, pb1)
    length = np.minimum(ta[:, 1], tb[:, 1]) - np.maximum(ta[:, 0], tb[:, 0])
    good = va & vb & (length > eps)
    return start[good], end[good]


#: Most candidate pairs :func:`_candidate_pairs` holds at once (memory stays bounded on big scenes).
_PAIR_CHUNK = 1 << 22


def _candidate_pairs(idx, lo, hi, part, eps):
    """Pairs of the triangles ``idx`` of different parts whose boxes ``lo``/``hi`` overlap.

    A sweep along the axis where the triangles spread most: sorted by their lower bound, each
    triangle meets the ones that start before it ends; those pairs are made a block of
    triangles at a time (at most about :data:`_PAIR_CHUNK` at once) and cut down at once to the
    pairs of different parts whose boxes overlap on every axis.
    """
    axis = int(np.argmax(hi[idx].max(0) - lo[idx].min(0)))
    order = idx[np.argsort(lo[idx, axis], kind="stable")]
    stop = np.searchsorted(lo[order, axis], hi[order, axis] + eps, side="right")
    counts = np.maximum(stop - np.arange(len(order)) - 1, 0)
    ends = np.cumsum(counts)
    out_a, out_b = [], []
    first = 0
    while first < len(order):
        last = max(int(np.searchsorted(ends, (ends[first] - counts[first]) + _PAIR_CHUNK, side="right")),
                   first + 1)
        c = counts[first:last]
        ia = np.repeat(np.arange(first, last), c)
        ib = ia + 1 + (np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c))
        a, b = order[ia], order[ib]
        keep = (part[a] != part[b]) & np.all((lo[a] <= hi[b] + eps) & (lo[b] <= hi[a] + eps), 1)
        out_a.append(a[keep])
        out_b.append(b[keep])
        first = last
    return np.concatenate(out_a), np.concatenate(out_b)


def _plane_section(tri, n, d, direction, eps):
    """Where triangles ``tri`` (N, 3, 3) meet the planes ``n · x = d``: the section's extent along
    ``direction`` (N, 2) as parameters, its two end points (N, 3) each, and whether it exists."""
    s = np.einsum("nkj,nj->nk", tri, n) - d[:, None]       # signed distances of the vertices
    s = np.where(np.abs(s) <= eps, 0.0, s)
    pts, have = [], []
    for i in range(3):                                     # vertices on the plane
        pts.append(tri[:, i])
        have.append(s[:, i] == 0.0)
    for i, j in ((0, 1), (1, 2), (2, 0)):                  # edges through the plane
        cross = s[:, i] * s[:, j] < 0.0
        w = np.where(cross, s[:, i] / np.where(cross, s[:, i] - s[:, j], 1.0), 0.0)
        pts.append(tri[:, i] + w[:, None] * (tri[:, j] - tri[:, i]))
        have.append(cross)
    pts, have = np.stack(pts, 1), np.stack(have, 1)        # (N, 6, 3), (N, 6)
    t = np.einsum("nkj,nj->nk", pts, direction)
    coplanar = np.all(s == 0.0, 1)
    exists = have.any(1) & ~coplanar
    t_lo = np.where(have, t, np.inf).min(1)
    t_hi = np.where(have, t, -np.inf).max(1)
    rows = np.arange(len(tri))
    p_lo = pts[rows, np.argmin(np.where(have, t, np.inf), 1)]
    p_hi = pts[rows, np.argmax(np.where(have, t, -np.inf), 1)]
    return np.stack([t_lo, t_hi], 1), p_lo, p_hi, exists


# ---------------------------------------------------------------------------
# per view
# ---------------------------------------------------------------------------
def _classify(me: MeshEdges, origin: np.ndarray, cos_crease: float):
    """Edge-level silhouette / border / crease flags for a camera at ``origin``."""
    o = np.append(origin, 1.0)
    side = me.planes @ o                                   # (E, 2) signed distances of the camera
    sil = me.two_faced & ((side[:, 0] > 0) != (side[:, 1] > 0))
    border = me.face_count == 1
    crease = ((me.cos_dihedral < cos_crease) | (me.face_count > 2)) & ~sil
    return sil, border, crease


def _sphere_contours(shape, origin: np.ndarray, focal: float):
    """Circumscribed polygon of the contour circle of an analytic sphere, as segments."""
    import mitsuba as mi

    m = np.asarray(mi.traverse(shape)["to_world"].matrix, dtype=np.float64).reshape(4, 4)
    lin = m[:3, :3]
    sv = np.linalg.svd(lin, compute_uv=False)
    if sv.max() - sv.min() > 1e-6 * sv.max():
        warnings.warn(f"mesh_lines: sphere {shape.id()!r} is scaled non-uniformly; no lines drawn for it")
        return None
    c, r = m[:3, 3], float(sv[0])
    w = origin - c
    d = float(np.linalg.norm(w))
    if d <= r * (1 + 1e-9):
        return None                                   # camera inside: no contour
    w /= d
    cc = c + w * (r * r / d)                            # centre of the tangent circle
    rho = r * math.sqrt(1.0 - (r / d) ** 2)
    dist = math.sqrt(d * d - r * r)                     # camera to the circle
    rho_px = focal * rho / max(dist - rho, 1e-12)       # generous projected radius
    # circumscribed polygon: edges never cross the sphere, deviation < 0.02 px
    m_seg = int(min(max(64, math.ceil(math.pi / math.sqrt(2 * 0.02 / max(rho_px, 1e-9)))), 1 << 16))
    a = np.cross(w, [1.0, 0.0, 0.0] if abs(w[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(w, a)
    phi = 2 * np.pi * np.arange(m_seg) / m_seg
    R = rho / math.cos(math.pi / m_seg)
    pts = cc + R * (np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b)
    return pts, np.roll(pts, -1, axis=0)


def _sample_segments(pa, pb, camera, k: int):
    """Screen-space samples of world segments (pa, pb), one pixel per major-axis column.

    Returns world positions (N, 3), the owning segment (N,) and the flat
    pixel index (N,) of every sample.
    """
    w2c = np.linalg.inv(camera.c2w)
    R, T = w2c[:3, :3], w2c[:3, 3]
    ca, cb = pa @ R.T + T, pb @ R.T + T
    za, zb = -ca[:, 2], -cb[:, 2]
    near = 1e-6
    # clip against the near plane (in 3D, before projection)
    keep = (za > near) | (zb > near)
    pa, pb, ca, cb, za, zb = pa[keep], pb[keep], ca[keep], cb[keep], za[keep], zb[keep]
    seg = np.flatnonzero(keep)
    with np.errstate(divide="ignore", invalid="ignore"):
        tcut = (near - za) / (zb - za)
    ia, ib = za <= near, zb <= near          # at most one of them per segment
    tcut = np.where(ia | ib, tcut, 0.0)[:, None]
    pa, pb = np.where(ia[:, None], pa + tcut * (pb - pa), pa), np.where(ib[:, None], pa + tcut * (pb - pa), pb)
    ca, cb = np.where(ia[:, None], ca + tcut * (cb - ca), ca), np.where(ib[:, None], ca + tcut * (cb - ca), cb)
    za, zb = np.maximum(-ca[:, 2], near), np.maximum(-cb[:, 2], near)

    f, W, H = camera.focal, camera.width, camera.height
    xa = np.stack([f * ca[:, 0] / za + 0.5 * W, -f * ca[:, 1] / za + 0.5 * H], 1)
    xb = np.stack([f * cb[:, 0] / zb + 0.5 * W, -f * cb[:, 1] / zb + 0.5 * H], 1)

    # Liang-Barsky clip of the 2D segment to the image rectangle
    d = xb - xa
    s0 = np.zeros(len(d))
    s1 = np.ones(len(d))
    for axis, size in ((0, W), (1, H)):
        for p, q in ((-d[:, axis], xa[:, axis]), (d[:, axis], size - xa[:, axis])):
            with np.errstate(divide="ignore", invalid="ignore"):
                r = q / p
            par = p == 0
            s0 = np.where(~par & (p < 0), np.maximum(s0, r), s0)
            s1 = np.where(~par & (p > 0), np.minimum(s1, r), s1)
            s1 = np.where(par & (q < 0), -1.0, s1)
    inside = s1 >= s0
    if not inside.any():
        return np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    pa, pb, za, zb, xa, d, s0, s1, seg = (a[inside] for a in (pa, pb, za, zb, xa, d, s0, s1, seg))

    # clipped screen endpoints, oriented along the major axis
    q0, q1 = xa + s0[:, None] * d, xa + s1[:, None] * d
    major = (np.abs(d[:, 0]) < np.abs(d[:, 1])).astype(np.int64)     # 0: x-major, 1: y-major
    idx = np.arange(len(major))
    a0, a1 = q0[idx, major], q1[idx, major]
    b0, b1 = q0[idx, 1 - major], q1[idx, 1 - major]
    swap = a1 < a0
    a0, a1 = np.where(swap, a1, a0), np.where(swap, a0, a1)
    b0, b1 = np.where(swap, b1, b0), np.where(swap, b0, b1)
    sA, sB = np.where(swap, s1, s0), np.where(swap, s0, s1)        # screen params of a0, a1
    # columns whose centre line c + 1/2 the segment crosses, half-open: [a0, a1)
    c_first = np.ceil(a0 - 0.5).astype(np.int64)
    c_last = np.ceil(a1 - 0.5).astype(np.int64) - 1
    ncol = np.maximum(c_last - c_first + 1, 0)

    # expand: one entry per (segment, column, sub-sample)
    n_per = ncol * k
    rep = np.repeat(np.arange(len(ncol)), n_per)
    local = np.arange(rep.size) - np.repeat(np.cumsum(n_per) - n_per, n_per)
    col = c_first[rep] + local // k
    sub = local % k
    a0r, a1r, b0r, b1r = a0[rep], a1[rep], b0[rep], b1[rep]
    span = a1r - a0r                                   # > 0 wherever a column is crossed
    u = (np.clip(col + (sub + 0.5) / k, a0r, a1r) - a0r) / span
    uc = (col + 0.5 - a0r) / span
    bc = b0r + uc * (b1r - b0r)
    row = np.floor(bc).astype(np.int64)
    mj = major[rep]
    px = np.where(mj == 0, col, row)
    py = np.where(mj == 0, row, col)
    ok = (px >= 0) & (px < W) & (py >= 0) & (py < H)
    # screen parameter along the near-clipped segment, then perspective-correct 3D parameter
    s = sA[rep] + u * (sB[rep] - sA[rep])
    zar, zbr = za[rep], zb[rep]
    t3 = s * zar / ((1.0 - s) * zbr + s * zar)
    pos = pa[rep] + t3[:, None] * (pb[rep] - pa[rep])
    return pos[ok], seg[rep][ok], (py * W + px)[ok]


def _visible(scene, origin: np.ndarray, pos: np.ndarray, rel_tol: float, abs_tol: float) -> np.ndarray:
    """Whether the camera sees each world point ``pos`` (one batched shadow-ray query)."""
    import drjit as dr
    import mitsuba as mi

    if len(pos) == 0:
        return np.zeros(0, bool)
    v = pos - origin[None, :]
    t = np.linalg.norm(v, axis=1)
    d = v / np.maximum(t, 1e-30)[:, None]
    maxt = t - (rel_tol * t + abs_tol)
    n = len(pos)
    o = np.broadcast_to(origin.astype(np.float32), (n, 3))
    from npr_mi.jit import upload

    ray = mi.Ray3f(upload(o, mi.Point3f), upload(d, mi.Vector3f))
    ray.maxt = upload(np.maximum(maxt, 0.0))
    blocked = scene.ray_test(ray, True)
    blocked = np.asarray(dr.detach(blocked), dtype=bool)
    return ~blocked & (maxt > 0)


def _scene_meshes(scene, include_emitters: bool):
    """World-space (vertices, faces) of each mesh and the analytic spheres of ``scene``."""
    import mitsuba as mi

    meshes, spheres, skipped = [], [], []
    for sh in scene.shapes():
        if sh.is_emitter() and not include_emitters:
            continue
        if sh.is_mesh():
            v = np.asarray(sh.vertex_positions_buffer(), dtype=np.float32).reshape(-1, 3)
            f = np.asarray(sh.faces_buffer(), dtype=np.uint32).reshape(-1, 3)
            meshes.append((v, f))
        elif int(sh.shape_type()) == int(mi.ShapeType.Sphere):
            spheres.append(sh)
        else:
            skipped.append(sh.id() or sh.class_name())
    if skipped:
        warnings.warn("mesh_lines: no lines drawn for non-mesh shapes " + ", ".join(map(str, skipped)))
    return meshes, spheres


def mesh_lines(scene, camera, crease_deg: float = 30.0, *, samples_per_pixel: float = 2.0,
               rel_tol: float = 1e-3, abs_tol: float = 1e-5, weld_tol: float = 1e-6,
               include_emitters: bool = False) -> dict[str, np.ndarray]:
    """Visible silhouette, crease and border lines of a scene's meshes.

    Parameters
    ----------
    scene : mitsuba.Scene
        The scene; all its shapes occlude, its triangle meshes (and analytic
        spheres) draw lines.
    camera : npr_mi.data.Camera
        The view.
    crease_deg : float, optional
        Dihedral angle between adjacent face normals above which an edge is a
        crease, in degrees within [0, 180).  Default 30.
    samples_per_pixel : float, optional
        Minimum number of visibility samples per pixel of projected edge
        length (> 0).  Default 2.
    rel_tol, abs_tol : float, optional
        A sample at distance ``t`` is visible when no surface lies on its
        camera ray before ``t - (rel_tol * t + abs_tol)``.  Defaults 1e-3 and
        1e-5 (scene units).
    weld_tol : float, optional
        Welding tolerance relative to each mesh's bounding-box diagonal, see
        :func:`edge_adjacency`.
    include_emitters : bool, optional
        Also draw the lines of emitting meshes (area lights).  Default False;
        they occlude either way.

    Returns
    -------
    dict of str to ndarray
        ``'silhouette'``, ``'crease'``, ``'border'``: (H, W) bool maps, each
        line pixel in exactly one of them (priority silhouette > border >
        crease).  ``'depth'``: (H, W) float32, the distance from the camera
        centre to the nearest visible line point in each line pixel (the
        dataset's depth convention), NaN elsewhere.

    Raises
    ------
    ValueError
        If the scene holds no triangle mesh or sphere, or on invalid
        arguments.
    """
    import mitsuba as mi

    from npr_mi.data.cameras import Camera

    if not isinstance(scene, mi.Scene):
        raise ValueError(f"scene: expected a mitsuba.Scene, got {type(scene).__name__}")
    if not isinstance(camera, Camera):
        raise ValueError(f"camera: expected an npr_mi.data.Camera, got {type(camera).__name__}")
    if not (0.0 <= float(crease_deg) < 180.0):
        raise ValueError(f"crease_deg: must lie in [0, 180), got {crease_deg}")
    if not (float(samples_per_pixel) > 0 and math.isfinite(samples_per_pixel)):
        raise ValueError(f"samples_per_pixel: must be a positive number, got {samples_per_pixel}")
    for name, val in (("rel_tol", rel_tol), ("abs_tol", abs_tol)):
        if not (float(val) >= 0 and math.isfinite(val)):
            raise ValueError(f"{name}: must be a finite number >= 0, got {val}")

    meshes, spheres = _scene_meshes(scene, include_emitters)
    if not meshes and not spheres:
        raise ValueError("scene: contains no triangle mesh to draw lines of")

    origin = camera.origin
    cos_crease = math.cos(math.radians(float(crease_deg)))
    # samples per major-axis column: spacing along the line is <= sqrt(2)/k px
    k = max(1, math.ceil(float(samples_per_pixel) * math.sqrt(2.0) - 1e-9))

    seg_a, seg_b, seg_type = [], [], []
    for v, f in meshes:
        me = _cached_adjacency(v, f, weld_tol)
        flags = _classify(me, origin, cos_crease)
        for ti, flag in enumerate(flags):                 # LINE_TYPES order
            e = me.edges[flag]
            seg_a.append(me.vertices[e[:, 0]])
            seg_b.append(me.vertices[e[:, 1]])
            seg_type.append(np.full(len(e), ti, np.int8))
    ia, ib = intersection_lines(meshes, crease_deg, weld_tol)
    if len(ia):
        seg_a.append(ia)
        seg_b.append(ib)
        seg_type.append(np.full(len(ia), LINE_TYPES.index("crease"), np.int8))
    for sh in spheres:
        poly = _sphere_contours(sh, origin, camera.focal)
        if poly is not None:
            seg_a.append(poly[0])
            seg_b.append(poly[1])
            seg_type.append(np.zeros(len(poly[0]), np.int8))
    H, W = camera.height, camera.width
    if not seg_a:  # no contour in view (e.g. the camera inside a sphere): no lines
        none = np.zeros((H, W), bool)
        return {"silhouette": none, "crease": none.copy(), "border": none.copy(),
                "depth": np.full((H, W), np.nan, np.float32)}
    pa, pb, stype = np.concatenate(seg_a), np.concatenate(seg_b), np.concatenate(seg_type)

    pos, seg, pix = _sample_segments(pa, pb, camera, k)
    vis = _visible(scene, origin, pos, float(rel_tol), float(abs_tol))
    depth_s = np.linalg.norm(pos - origin[None, :], axis=1)

    out: dict[str, np.ndarray] = {}
    depth = np.full(H * W, np.inf)
    taken = np.zeros(H * W, bool)
    for ti, name in enumerate(LINE_TYPES):
        sel = vis & (stype[seg] == ti)
        d_t = np.full(H * W, np.inf)
        np.minimum.at(d_t, pix[sel], depth_s[sel])
        m = np.isfinite(d_t) & ~taken
        depth[m] = d_t[m]
        taken |= m
        out[name] = m.reshape(H, W)
    depth[~taken] = np.nan
    out["depth"] = depth.reshape(H, W).astype(np.float32)
    return {"silhouette": out["silhouette"], "crease": out["crease"], "border": out["border"],
            "depth": out["depth"]}
