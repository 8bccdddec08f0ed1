"""Procedural multi-part scenes: small parts, thin bars and narrow gaps.

Two assemblies of closed, welded triangle meshes (one OBJ per material, faces
wound outward), normalised together so that the scene's box fits [-1, 1]³,
centred:

* ``bricks`` — a toy-brick model on a base plate: bricks of 1x1 to 2x4 studs on
  two levels, cylindrical studs on every exposed top, a cross-section axle on
  two posts, and two thin vertical rods.  Neighbouring parts stand 1, 2 and 3
  *fine voxels* apart (a fine voxel is 2/256 of the normalised box: one cell of a
  256³ grid), the rods are about 3 fine voxels thick and 3 apart, the studs 4
  tall.  The scene the fine-geometry settings are tuned on.
* ``truss`` — a small truss bridge: two chords joined by verticals and
  diagonals (bars 3-5 fine voxels thick), a deck of planks 1-3 fine voxels
  apart, and bolt heads.  Held out of tuning; reported separately.

:data:`GAPS` lists, per scene, the gaps between neighbouring parts in fine
voxels (what a test or a benchmark can check survives a fit).  Lengths below
are in *model units* (one stud pitch of the bricks, 1 m of the bridge) before
normalisation; :func:`build` returns the normalised meshes and the scale.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "assemblies"
FINE = 2.0 / 256.0  #: one fine voxel of the normalised box

# --- brick proportions (stud pitch 1) ------------------------------------
PLATE_H = 0.4
BRICK_H = 1.2
STUD_R = 0.3
STUD_H = 0.2
#: Parts that stand on another reach this far into it (in fine voxels): touching coplanar faces
#: would make the hidden bottom edges of a part count as contours of the ground truth.
EMBED = 1.0


def box(lo, hi):
    """Vertices (8, 3) and outward triangles (12, 3) of an axis-aligned box."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    # vertex index = 4 x + 2 y + z
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return v, np.array(f)


def bar(p0, p1, width, height, up=(0.0, 1.0, 0.0)):
    """A box of cross-section ``width`` x ``height`` along the segment p0 -> p1."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    a = p1 - p0
    length = np.linalg.norm(a)
    a /= length
    up = np.asarray(up, float)
    if abs(a @ up) > 0.99:
        up = np.array([1.0, 0.0, 0.0])
    b = np.cross(up, a)
    b /= np.linalg.norm(b)
    c = np.cross(a, b)
    v, f = box((0, -width / 2, -height / 2), (length, width / 2, height / 2))
    R = np.stack([a, b, c], axis=1)  # local x, y, z -> a, b, c
    return p0 + v @ R.T, f


def cylinder(base, radius, height, n=32):
    """A closed cylinder along +y standing on ``base`` (n side quads, two fans)."""
    bx, by, bz = map(float, base)
    t = 2 * np.pi * np.arange(n) / n
    ring = np.stack([bx + radius * np.cos(t), np.zeros(n), bz + radius * np.sin(t)], axis=1)
    lo, hi = ring + [0, by, 0], ring + [0, by + height, 0]
    v = np.concatenate([lo, hi, [[bx, by, bz], [bx, by + height, bz]]])
    c0, c1 = 2 * n, 2 * n + 1
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [(i, n + j, j), (i, n + i, n + j)]   # side, outward
        f += [(c0, i, j), (c1, n + j, n + i)]     # bottom (down), top (up)
    return v, np.array(f)


def cross_axle(x0, x1, centre_yz, arm, thick):
    """A '+'-section axle along x: two crossed bars of section ``arm`` x ``thick``."""
    y, z = centre_yz
    a = box((x0, y - thick / 2, z - arm / 2), (x1, y + thick / 2, z + arm / 2))
    b = box((x0, y - arm / 2, z - thick / 2), (x1, y - thick / 2, z + thick / 2))
    c = box((x0, y + thick / 2, z - thick / 2), (x1, y + arm / 2, z + thick / 2))
    return merge([a, b, c])


def merge(parts):
    """One mesh from several (vertices, faces) pairs."""
    vs, fs, off = [], [], 0
    for v, f in parts:
        vs.append(np.asarray(v, float))
        fs.append(np.asarray(f) + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs)


def _brick(x0, x1, z0, z1, level, covered=(), gaps=(0, 0, 0, 0), e=0.0):
    """A brick over stud cells [x0, x1) x [z0, z1) on level (0 = on the plate),
    shrunk by ``gaps`` (left, right, front, back, model units), reaching ``e`` into
    what it stands on, with studs on the cells not in ``covered``."""
    gl, gr, gf, gb = gaps
    y0 = PLATE_H + level * BRICK_H
    parts = [box((x0 + gl, y0 - e, z0 + gf), (x1 - gr, y0 + BRICK_H, z1 - gb))]
    for i in range(x0, x1):
        for k in range(z0, z1):
            if (i, k) not in covered:
                parts.append(cylinder((i + 0.5, y0 + BRICK_H - e, k + 0.5), STUD_R, STUD_H + e))
    return merge(parts)


def bricks_parts():
    """Material -> (vertices, faces) of the brick model in model units (stud pitch 1)."""
    g = FINE / _bricks_scale()  # one fine voxel in model units
    e = EMBED * g
    parts = {}
    red_cover = {(i, k) for i in (1, 2) for k in (0, 1)}  # under the green brick
    parts["red"] = _brick(0, 4, 0, 2, 0, red_cover, gaps=(0, 0.5 * g, 0, 1.0 * g), e=e)
    parts["blue"] = _brick(4, 6, 0, 2, 0, gaps=(0.5 * g, 0, 0, 0), e=e)            # 1 voxel from red
    parts["yellow"] = _brick(0, 4, 2, 3, 0, gaps=(0, 0, 1.0 * g, 0), e=e)          # 2 voxels from red
    parts["green"] = _brick(1, 3, 0, 2, 1, e=e)
    posts = []
    for x in (1, 6):  # two-brick posts carrying the axle
        b = box((x + 0.1, PLATE_H - e, 4.1), (x + 0.9, PLATE_H + 2 * BRICK_H, 4.9))
        posts.append(b)
    parts["white"] = merge(posts)
    y_axle = PLATE_H + 2 * BRICK_H + 0.24 - e  # resting in notches of the posts
    parts["axle"] = cross_axle(0.3, 7.7, (y_axle, 4.5), arm=0.48, thick=0.16)
    # two thin rods, 3 fine voxels apart, on the plate's far corner
    r = 1.6 * g
    x_rod = 7.5
    rods = [cylinder((x_rod, PLATE_H - e, 0.5), r, 3.0 + e, n=16),
            cylinder((x_rod, PLATE_H - e, 0.5 + 2 * r + 3 * g), r, 3.0 + e, n=16)]
    parts["rods"] = merge(rods)
    # the plate: studs where nothing stands (bricks cover x 0-6, z 0-3; posts at x 1, 6, z 4)
    covered = {(i, k) for i in range(6) for k in range(3)} | {(1, 4), (6, 4), (7, 0)}
    studs = [cylinder((i + 0.5, PLATE_H - e, k + 0.5), STUD_R, STUD_H + e)
             for i in range(8) for k in range(6) if (i, k) not in covered]
    parts["plate"] = merge([box((0, 0, 0), (8, PLATE_H, 6))] + studs)
    return parts


def _bricks_scale():
    # largest extent of the model: the plate's 8 studs (x); the scene is normalised by it
    return 2.0 / 8.0


def truss_parts():
    """Material -> (vertices, faces) of the truss bridge in model units (1 m)."""
    g = FINE / _truss_scale()
    e = EMBED * g
    L, H, W = 8.0, 1.6, 2.0      # span, height, width
    t = 4.0 * g                  # bar thickness: 4 fine voxels
    steel = []
    for z in (0.0, W):
        steel.append(bar((0, 0, z), (L, 0, z), t, t))        # bottom chord
        steel.append(bar((1, H, z), (L - 1, H, z), t, t))    # top chord
        for i in range(1, 8):
            steel.append(bar((i, 0, z), (i, H, z), 3 * g, 3 * g))   # verticals, 3 voxels
        for i in range(0, 8):
            a, b = (i, 0, z), (i + 1, H, z)
            if i >= 4:
                a, b = (i + 1, 0, z), (i, H, z)
            if 1 <= i <= 6:
                steel.append(bar(a, b, 3 * g, 3 * g))
        steel.append(bar((0, 0, z), (1, H, z), t, t))         # end posts
        steel.append(bar((L, 0, z), (L - 1, H, z), t, t))
    for i in range(1, 8, 2):                                  # top cross beams
        steel.append(bar((i, H, 0), (i, H, W), t, t))
    # deck: planks across the span, gaps of 1, 2 and 3 fine voxels in turn
    planks, x = [], 0.1
    k = 0
    while x < L - 0.1:
        w = 0.5
        planks.append(box((x, 0.5 * t - e, 0.1), (min(x + w, L - 0.1), 0.5 * t + 0.12, W - 0.1)))
        x += w + (1 + k % 3) * g
        k += 1
    bolts = [cylinder((i, H + 0.5 * t - e, z), 2.5 * g, 2.0 * g + e, n=12) for i in range(1, 8) for z in (0.0, W)]
    return {"steel": merge(steel), "deck": merge(planks), "bolts": merge(bolts)}


def _truss_scale():
    return 2.0 / 8.0


#: Gaps between neighbouring parts, in fine voxels, per scene.
GAPS = {"bricks": {"red-blue": 1.0, "red-yellow": 2.0, "rod-rod": 3.0},
        "truss": {"planks": (1.0, 2.0, 3.0)}}

#: Linear-RGB base colours of the materials.
COLOURS = {
    "red": (0.62, 0.06, 0.05), "blue": (0.05, 0.20, 0.62), "yellow": (0.85, 0.62, 0.05),
    "green": (0.10, 0.45, 0.12), "white": (0.82, 0.82, 0.80), "axle": (0.18, 0.18, 0.20),
    "rods": (0.30, 0.30, 0.32), "plate": (0.45, 0.46, 0.48),
    "steel": (0.45, 0.18, 0.10), "deck": (0.55, 0.40, 0.24), "bolts": (0.20, 0.20, 0.22),
}


def build(name: str):
    """Normalised meshes of scene ``name``: ({material: (V, F)}, scale, offset) with
    ``normalised = scale * (model - offset)``."""
    parts = {"bricks": bricks_parts, "truss": truss_parts}[name]()
    allv = np.concatenate([v for v, _ in parts.values()])
    lo, hi = allv.min(0), allv.max(0)
    scale = 2.0 / float(np.max(hi - lo))
    offset = 0.5 * (lo + hi)
    return {m: (scale * (v - offset), f) for m, (v, f) in parts.items()}, scale, offset


SCENE_XML = """<scene version="3.0.0">
    <!-- {title} (scenes/assemblies.py): {n} parts' meshes, normalised to [-1, 1]^3. Lit as spot.xml. -->
    <default name="spp" value="128"/>
    <default name="res" value="256"/>
    <integrator type="path">
        <integer name="max_depth" value="3"/>
        <boolean name="hide_emitters" value="true"/>
    </integrator>
{shapes}
    <emitter type="directional">
        <vector name="direction" value="-0.45, -0.75, -0.5"/>
        <rgb name="irradiance" value="3.0, 3.0, 3.0"/>
    </emitter>
    <emitter type="constant">
        <rgb name="radiance" value="0.25, 0.25, 0.25"/>
    </emitter>
</scene>
"""

SHAPE_XML = """    <shape type="obj" id="{name}_{m}">
        <string name="filename" value="assemblies/{name}_{m}.obj"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="roughplastic">
            <rgb name="diffuse_reflectance" value="{r:.3f}, {g:.3f}, {b:.3f}"/>
            <float name="alpha" value="0.25"/>
        </bsdf>
    </shape>"""

TITLES = {"bricks": "A toy-brick model with studs, an axle, thin rods and 1-3 voxel gaps",
          "truss": "A truss bridge of thin bars with a deck of planks 1-3 voxels apart (held out)"}


def write(name: str, write_obj) -> list[Path]:
    """Write ``assemblies/<name>_<material>.obj`` and ``<name>.xml``; returns the paths."""
    OUT.mkdir(exist_ok=True)
    meshes, _, _ = build(name)
    written = []
    for m, (v, f) in meshes.items():
        p = OUT / f"{name}_{m}.obj"
        write_obj(p, v, f, f"{name}: {m} parts, normalised (scenes/assemblies.py)")
        written.append(p)
    shapes = "\n".join(SHAPE_XML.format(name=name, m=m, r=COLOURS[m][0], g=COLOURS[m][1], b=COLOURS[m][2])
                       for m in meshes)
    xml = HERE / f"{name}.xml"
    xml.write_text(SCENE_XML.format(title=TITLES[name], n=len(meshes), shapes=shapes))
    return written + [xml]
