"""Generate the procedural assets of the scenes in this folder.

Writes, next to this file:

* ``torus.obj`` — a torus (major radius 1, minor radius 0.35, 96 x 48 quads split into triangles),
  axis along +z, used by ``primitives.xml``;
* ``sphere.obj`` — a unit UV sphere (64 x 32), used by ``primitives.xml`` (a mesh rather than
  Mitsuba's analytic sphere so that ground-truth mesh lines see its edges);
* ``sky.exr`` — a 128 x 64 latitude-longitude environment map in Mitsuba's ``envmap``
  convention (+y up): a blue-to-white sky gradient, a dim brown ground and a broad warm sun
  lobe, used by ``bunny.xml``;
* ``cow.ply``, ``teapot.ply``, ``rocker-arm.ply`` — the meshes ``cow.obj``, ``teapot.obj`` and
  ``rocker-arm.obj`` (no UVs) normalised so their bounding box fits [-1, 1]³, centred, with
  per-vertex colours of a 3-D checker in that normalised object space (:func:`checker_colors`:
  cubes of :data:`CHECKER_CELL`, the four hues of :data:`CHECKER_PALETTE`, neighbours always
  differ), stored as float ``red green blue`` vertex properties that Mitsuba's PLY loader
  exposes as the mesh attribute ``vertex_color``; used by ``cow.xml``, ``teapot.xml`` and
  ``rocker-arm.xml`` through a ``mesh_attribute`` texture;
* ``bricks.xml``, ``truss.xml`` and their meshes in ``assemblies/`` — the procedural multi-part
  scenes of ``assemblies.py`` (small parts, thin bars, gaps of 1-3 voxels of a 256³ grid);
* ``cow-point.xml``, ``teapot-point.xml``, ``rocker-arm-point.xml`` — those three scenes with
  their sun replaced by a point light (:func:`point_xml`), held out too;
* ``cow-sky.xml``, ``teapot-sky.xml``, ``rocker-arm-sky.xml`` — those three scenes lit by
  ``sky.exr`` alone (:func:`sky_xml`), held out of tuning like them;
* ``placed/<scene>_<placement>.xml`` — every scene of :data:`PLACED_SCENES` moved to the
  placements of :data:`PLACEMENTS` (:func:`placed_xml`): its bounding box at half-size 0.5 or
  1.5, or at half-size 1 centred on (0.3, -0.2, 0.25); light positions move with the shapes.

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


# ---------------------------------------------------------------- coloured meshes ---
#: The shipped meshes without UVs that get a vertex-colour checker (``<name>.obj`` -> ``<name>.ply``).
COLOURED_MESHES = ("cow", "teapot", "rocker-arm")
ASSEMBLIES = ("bricks", "truss")
#: Edge of the checker cubes in the normalised object space ([-1, 1]³): about 26 voxels of a
#: 128³ grid over the box, so a fitted albedo grid can resolve the pattern.
CHECKER_CELL = 0.45
#: Offset of the checker lattice, so that cell faces do not fall on symmetry planes of the meshes.
CHECKER_PHASE = (0.13, 0.07, 0.21)
#: The four linear-RGB reflectances of the checker: terracotta, moss green, slate blue, cream.
CHECKER_PALETTE = np.array([[0.70, 0.28, 0.14], [0.30, 0.55, 0.20], [0.20, 0.32, 0.70], [0.85, 0.78, 0.55]])


def read_obj(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float64 and triangles (F, 3) int64 of a Wavefront OBJ (polygons fan-split)."""
    verts, faces = [], []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            idx = [int(t.split("/")[0]) for t in parts[1:]]
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
    return np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64)


def normalise(verts: np.ndarray) -> np.ndarray:
    """``verts`` moved and scaled uniformly so that their bounding box is centred and fits [-1, 1]³."""
    lo, hi = verts.min(0), verts.max(0)
    return (verts - (lo + hi) / 2) / (np.max(hi - lo) / 2)


def checker_index(points: np.ndarray, cell: float = CHECKER_CELL, phase=CHECKER_PHASE) -> np.ndarray:
    """Palette index (0..3) of the 3-D checker at ``points`` (N, 3).

    Cell ``(i, j, k) = floor((p - phase) / cell)`` gets ``(i + 2 j + 3 k) mod 4``: a step along
    any axis changes the index, so neighbouring cells always differ.
    """
    ijk = np.floor((np.asarray(points, np.float64) - np.asarray(phase)) / cell).astype(np.int64)
    return (ijk[:, 0] + 2 * ijk[:, 1] + 3 * ijk[:, 2]) % 4


def checker_colors(points: np.ndarray) -> np.ndarray:
    """(N, 3) linear RGB of the 3-D checker (:data:`CHECKER_PALETTE`) at ``points``."""
    return CHECKER_PALETTE[checker_index(points)]


def write_ply(path: Path, verts: np.ndarray, faces: np.ndarray, colors: np.ndarray, comment: str) -> None:
    """Binary little-endian PLY with float positions and float ``red green blue`` vertex colours."""
    header = ("ply\nformat binary_little_endian 1.0\n" + f"comment {comment}\n"
              f"element vertex {len(verts)}\n"
              + "".join(f"property float {n}\n" for n in ("x", "y", "z", "red", "green", "blue"))
              + f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    vd = np.zeros(len(verts), dtype=[("p", "<f4", 3), ("c", "<f4", 3)])
    vd["p"], vd["c"] = verts, colors
    fd = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", 3)])
    fd["n"], fd["i"] = 3, faces
    path.write_bytes(header.encode("ascii") + vd.tobytes() + fd.tobytes())


# ---------------------------------------------------------------- placements ---
#: The scenes written at every placement (``<scene>.xml`` next to this file).
PLACED_SCENES = ("spot", "fandisk", "primitives", "bunny", "cow", "teapot", "rocker-arm")
#: Placement name -> (half-size of the bounding box's largest extent, centre of the box).
PLACEMENTS = {
    "half0.5": (0.5, (0.0, 0.0, 0.0)),
    "half1.5": (1.5, (0.0, 0.0, 0.0)),
    "offset": (1.0, (0.3, -0.2, 0.25)),
}
#: Emitters that carry no position (left as they are by a placement).
_DIRECTIONAL_EMITTERS = ("directional", "constant", "envmap")


def _vec(x) -> str:
    return ", ".join(f"{float(v):.6g}" for v in x)


def _read_scene(scene_xml):
    """The element tree of a scene file, its comments kept."""
    import xml.etree.ElementTree as ET

    return ET.parse(scene_xml, parser=ET.XMLParser(target=ET.TreeBuilder(insert_comments=True)))


def _scene_text(tree, note: str) -> str:
    """The text of a scene tree, with the comment ``note`` first and four-space indents."""
    import xml.etree.ElementTree as ET

    root = tree.getroot()
    root.insert(0, ET.Comment(f" {note} "))
    ET.indent(tree, space="    ")
    return ET.tostring(root, encoding="unicode") + "\n"


def placed_xml(scene_xml, half_size: float, centre, bbox) -> str:
    """The text of scene ``scene_xml`` moved so that its bounding box has ``half_size`` and ``centre``.

    Every top-level shape gets, after its own ``to_world``, the map
    ``p -> centre + k (p - m)`` with ``m`` the centre of ``bbox`` (the scene's bounding box,
    ``(min xyz, max xyz)``) and ``k = half_size / h`` (``h`` half its largest extent).  Point
    lights move the same way and their intensity scales by ``k²`` (the same irradiance on
    the object); the preview camera's ``lookat`` moves too.  Directional, constant and
    environment lights stay as they are.  Relative file names are rewritten for the
    ``placed/`` folder.

    Raises
    ------
    ValueError
        ``half_size`` is not > 0, or the scene has an emitter with a position other than a
        point light.
    """
    import os
    import xml.etree.ElementTree as ET

    scene_xml = Path(scene_xml)
    if not half_size > 0:
        raise ValueError(f"half_size: must be > 0, got {half_size}")
    lo, hi = (np.asarray(b, np.float64) for b in bbox)
    m = (lo + hi) / 2
    k = float(half_size) / (np.max(hi - lo) / 2)
    c = np.asarray(centre, np.float64)
    move = lambda p: c + k * (np.asarray(p, np.float64) - m)  # noqa: E731
    tree = _read_scene(scene_xml)
    root = tree.getroot()
    out_dir = scene_xml.parent / "placed"
    for el in root.iter("string"):
        if el.get("name") == "filename" and not Path(el.get("value")).is_absolute():
            el.set("value", os.path.relpath(scene_xml.parent / el.get("value"), out_dir).replace(os.sep, "/"))
    for shape in root.findall("shape"):
        tf = next((t for t in shape.findall("transform") if t.get("name") == "to_world"), None)
        if tf is None:
            tf = ET.SubElement(shape, "transform", name="to_world")
        ET.SubElement(tf, "translate", value=_vec(-m))
        ET.SubElement(tf, "scale", value=f"{k:.8g}")
        ET.SubElement(tf, "translate", value=_vec(c))
    for em in root.findall("emitter"):
        kind = em.get("type")
        if kind in _DIRECTIONAL_EMITTERS:
            continue
        if kind != "point":
            raise ValueError(f"{scene_xml}: cannot move a {kind!r} emitter")
        for pt in em.findall("point"):
            if pt.get("name") == "position":
                p = ([float(v) for v in pt.get("value").split(",")] if pt.get("value") is not None
                     else [float(pt.get(a, 0)) for a in "xyz"])
                for a in ("x", "y", "z", "value"):
                    pt.attrib.pop(a, None)
                pt.set("value", _vec(move(p)))
        for it in em:
            if it.get("name") == "intensity" and it.tag in ("rgb", "float"):
                vals = [float(v) * k * k for v in it.get("value").split(",")]
                it.set("value", _vec(vals))
    for look in root.iter("lookat"):
        for a in ("origin", "target"):
            look.set(a, _vec(move([float(v) for v in look.get(a).split(",")])))
    return _scene_text(tree, f"Made by scenes/generate.py from ../{scene_xml.name}: its bounding box moved to "
                             f"half-size {half_size:g}, centre ({_vec(c)}).")


# ---------------------------------------------------------------- sky-lit variants ---
#: The held-out scenes also written lit by ``sky.exr`` alone (``<scene>-sky.xml``), held out too.
SKY_SCENES = COLOURED_MESHES


def sky_xml(scene_xml) -> str:
    """The text of scene ``scene_xml`` with its emitters (and the comments just above them)
    replaced by one ``envmap`` emitter of ``sky.exr``: the same object under a sky."""
    import xml.etree.ElementTree as ET

    scene_xml = Path(scene_xml)
    tree = _read_scene(scene_xml)
    root = tree.getroot()
    kept, comments = [], []  # comments wait for the element they introduce
    for el in root:
        if el.tag is ET.Comment:
            comments.append(el)
            continue
        if el.tag != "emitter":
            kept += comments + [el]
        comments = []
    root[:] = kept + comments
    em = ET.SubElement(root, "emitter", type="envmap")
    ET.SubElement(em, "string", name="filename", value="sky.exr")
    return _scene_text(tree, f"Made by scenes/generate.py from {scene_xml.name}: the same object lit by "
                             f"sky.exr alone (its sun and constant ambient removed).")


# -------------------------------------------------------------- point-lit variants ---
#: The held-out scenes also written with their sun replaced by a point light (``<scene>-point.xml``).
POINT_SCENES = COLOURED_MESHES

#: The point light of those variants: at this distance from the origin, toward where the sun
#: came from, with this intensity (primitives.xml's light stands 5.2 away at intensity 30).
POINT_DISTANCE = 5.0
POINT_INTENSITY = 30.0


def point_xml(scene_xml) -> str:
    """The text of scene ``scene_xml`` with its directional emitter replaced by a ``point``
    emitter :data:`POINT_DISTANCE` from the origin in the direction the sun came from, of
    :data:`POINT_INTENSITY`; the other emitters stay.  Its light falls off across the object
    (by about (5 ± 1)² / 5²) and reaches each point from its own direction."""
    import xml.etree.ElementTree as ET

    scene_xml = Path(scene_xml)
    tree = _read_scene(scene_xml)
    root = tree.getroot()
    suns = [el for el in root if el.tag == "emitter" and el.get("type") == "directional"]
    if len(suns) != 1:
        raise ValueError(f"{scene_xml}: expected one directional emitter, found {len(suns)}")
    sun = suns[0]
    travel = np.array([float(v) for v in sun.find("vector[@name='direction']").get("value").split(",")])
    pos = -travel / np.linalg.norm(travel) * POINT_DISTANCE
    point = ET.Element("emitter", type="point")
    ET.SubElement(point, "point", name="position", value=_vec(pos))
    ET.SubElement(point, "rgb", name="intensity", value=", ".join([f"{POINT_INTENSITY:g}"] * 3))
    i = list(root).index(sun)
    root[i] = point
    if i > 0 and root[i - 1].tag is ET.Comment:  # the sun's own comment
        root[i - 1].text = f" key light: a point light {POINT_DISTANCE:g} away, where the sun came from "
    return _scene_text(tree, f"Made by scenes/generate.py from {scene_xml.name}: its sun replaced by a point "
                             f"light (the constant ambient kept).")


def write_placements(names=PLACED_SCENES) -> list[Path]:
    """Write ``placed/<scene>_<placement>.xml`` for every scene of ``names`` (Mitsuba finds their boxes)."""
    import mitsuba as mi

    (HERE / "placed").mkdir(exist_ok=True)
    written = []
    for name in names:
        src = HERE / f"{name}.xml"
        bb = mi.load_file(str(src), spp="1", res="8").bbox()
        for placement, (half, centre) in PLACEMENTS.items():
            out = HERE / "placed" / f"{name}_{placement}.xml"
            out.write_text(placed_xml(src, half, centre, (bb.min, bb.max)))
            written.append(out)
    return written


def main() -> None:
    import sys

    sys.path.insert(0, str(HERE.parent))
    import npr_mi  # noqa: F401  (selects the Mitsuba variant)
    from npr_mi.data.exr import write_exr

    v, f = torus_mesh()
    write_obj(HERE / "torus.obj", v, f, "torus: major radius 1, minor radius 0.35 (scenes/generate.py)")
    v, f = sphere_mesh()
    write_obj(HERE / "sphere.obj", v, f, "unit UV sphere (scenes/generate.py)")
    write_exr(HERE / "sky.exr", {"": sky_envmap()})
    for name in COLOURED_MESHES:
        v, f = read_obj(HERE / f"{name}.obj")
        v = normalise(v)
        write_ply(HERE / f"{name}.ply", v, f, checker_colors(v),
                  f"{name}.obj normalised to [-1, 1]^3 with a 3-D checker in vertex colours (scenes/generate.py)")
    sys.path.insert(0, str(HERE))
    import assemblies

    for name in ASSEMBLIES:
        assemblies.write(name, write_obj)
    for name in SKY_SCENES:
        (HERE / f"{name}-sky.xml").write_text(sky_xml(HERE / f"{name}.xml"))
    for name in POINT_SCENES:
        (HERE / f"{name}-point.xml").write_text(point_xml(HERE / f"{name}.xml"))
    placed = write_placements()
    print(f"wrote torus.obj, sphere.obj, sky.exr, {', '.join(n + '.ply' for n in COLOURED_MESHES)}, "
          f"{', '.join(n + '.xml' for n in ASSEMBLIES)} with assemblies/, "
          f"{', '.join(n + '-sky.xml' for n in SKY_SCENES)}, {', '.join(n + '-point.xml' for n in POINT_SCENES)} "
          f"and {len(placed)} scenes in placed/")


if __name__ == "__main__":
    main()
