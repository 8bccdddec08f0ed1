"""Light descriptions: a scene's emitters as plain JSON dicts, and back to Mitsuba.

A dataset stores its lights in ``lights.json``: a JSON **list** of dicts, one
per emitter of the scene, in the scene's world coordinates and linear RGB.

================  ==============================================================
``type``          keys (all lists of floats unless stated)
================  ==============================================================
``directional``   ``direction`` (3, unit: the direction the light *travels*,
                  i.e. from the light towards the scene), ``irradiance`` (RGB,
                  W/m² on a surface facing the light)
``point``         ``position`` (3), ``intensity`` (RGB, W/sr; irradiance at
                  distance r is ``intensity / r²``)
``constant``      ``radiance`` (RGB, radiance arriving from every direction:
                  the ambient term)
``envmap``        ``filename`` (str, an EXR next to ``lights.json``, lat-long
                  in Mitsuba's ``envmap`` convention, linear RGB), ``scale``
                  (float), ``to_world`` (4×4 row-major)
``spot``          ``position`` (3), ``direction`` (3), ``intensity`` (RGB),
                  ``cutoff_angle`` / ``beam_width`` (degrees)
``area``          ``shape`` (str, the emitting shape's id), ``radiance`` (RGB,
                  or null when textured)
``other``         ``class`` (str, the Mitsuba class name): described only
================  ==============================================================

Every dict also has ``id`` (the emitter's id in the scene, possibly empty).
:func:`light_to_mitsuba` turns a dict back into a ``mi.load_dict``
description, so a fit can shade with exactly the lights that rendered the
dataset.
"""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np

from npr_mi.utils import atomic_path

LIGHT_TYPES = ("directional", "point", "constant", "envmap", "spot", "area", "other")


def _vec(v) -> list[float]:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    return [float(x) for x in a]


def _rgb(params, key) -> list[float] | None:
    """An RGB value from a traversed parameter (a uniform texture ``key.value`` or a colour)."""
    for k in (f"{key}.value", key):
        if k in params.keys():
            a = np.asarray(params[k], dtype=np.float64).reshape(-1)
            return [float(a[0])] * 3 if a.size == 1 else [float(x) for x in a[:3]]
    return None


def _matrix(t) -> np.ndarray:
    m = np.asarray(t.matrix, dtype=np.float64)
    return m.reshape(4, 4) if m.size == 16 else m[..., 0].reshape(4, 4)


def _envmap_image(emitter, params) -> tuple[np.ndarray | None, str | None]:
    """The envmap's source file (if it can be found) or its pixel data without wrap padding."""
    m = re.search(r'filename\s*=\s*"([^"]*)"', str(emitter))
    fname = m.group(1) if m else None
    data = np.asarray(params["data"], dtype=np.float32) if "data" in params.keys() else None
    if data is not None and data.ndim == 3 and data.shape[1] > 2:
        # Mitsuba pads the lat-long image with one wrapped column on each side
        if np.array_equal(data[:, 0], data[:, -2]) and np.array_equal(data[:, -1], data[:, 1]):
            data = data[:, 1:-1]
        data = data[..., :3]
    return data, fname


def scene_lights(scene, out_dir=None, scene_dir=None) -> list[dict]:
    """Describe the emitters of a loaded Mitsuba scene as JSON-ready dicts.

    Parameters
    ----------
    scene : mi.Scene
        A loaded scene.
    out_dir : str or Path, optional
        Where environment maps are written (``envmap.exr``, ``envmap_1.exr``,
        ...).  Without it, envmap entries carry no pixels (``filename`` null).
    scene_dir : str or Path, optional
        Folder of the scene file, to copy an envmap's source EXR unchanged.

    Returns
    -------
    list of dict
        See the module docstring for the keys of each type.
    """
    import mitsuba as mi

    lights, n_env = [], 0
    for em in scene.emitters():
        cls = em.class_name()
        params = mi.traverse(em)
        d: dict = {"id": em.id()}
        if cls == "DirectionalEmitter":
            m = _matrix(params["to_world"])
            w = m[:3, :3] @ np.array([0.0, 0.0, 1.0])
            d.update(type="directional", direction=_vec(w / np.linalg.norm(w)),
                     irradiance=_rgb(params, "irradiance"))
        elif cls == "PointLight":
            d.update(type="point", position=_vec(params["position"]), intensity=_rgb(params, "intensity"))
        elif cls == "ConstantBackgroundEmitter":
            d.update(type="constant", radiance=_rgb(params, "radiance"))
        elif cls == "EnvironmentMapEmitter":
            data, src = _envmap_image(em, params)
            fname = None
            if out_dir is not None:
                fname = "envmap.exr" if n_env == 0 else f"envmap_{n_env}.exr"
                dst = Path(out_dir) / fname
                src_path = Path(scene_dir) / src if (src and scene_dir) else (Path(src) if src else None)
                if src_path is not None and src_path.is_file() and src_path.suffix.lower() == ".exr":
                    with atomic_path(dst) as tmp:
                        shutil.copyfile(src_path, tmp)
                elif data is not None:
                    from .exr import write_exr

                    write_exr(dst, {"": data})
                else:
                    fname = None
            n_env += 1
            d.update(type="envmap", filename=fname, scale=float(np.asarray(params["scale"]).reshape(-1)[0]),
                     to_world=_matrix(params["to_world"]).tolist())
        elif cls == "SpotLight":
            m = _matrix(params["to_world"])
            d.update(type="spot", position=_vec(m[:3, 3]),
                     direction=_vec(m[:3, 2] / np.linalg.norm(m[:3, 2])),
                     intensity=_rgb(params, "intensity"))
            s = str(em)
            for key in ("cutoff_angle", "beam_width"):
                mm = re.search(key + r"\s*=\s*([-0-9.eE]+)", s)
                if mm:
                    d[key] = float(mm.group(1))
        elif cls == "AreaLight":
            shape = em.get_shape() if hasattr(em, "get_shape") else None
            d.update(type="area", shape=shape.id() if shape is not None else "",
                     radiance=_rgb(params, "radiance"))
        else:
            d.update({"type": "other", "class": cls})
        lights.append(d)
    return lights


def _finite_vector(v, n: int) -> bool:
    if not isinstance(v, list) or len(v) != n:
        return False
    return all(isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(float(x))
               if not isinstance(x, int) or abs(x) < 2 ** 63 else False for x in v)


_VECTORS = {"direction": 3, "position": 3}
_COLOURS = ("irradiance", "intensity", "radiance")


def validate_lights(lights, where: str = "lights") -> list[dict]:
    """Check a list of light dicts; raise ``ValueError`` naming ``where`` and the entry.

    Besides the keys of each type (module docstring), positions and directions
    must be 3 finite numbers (a direction non-zero), colours 3 finite numbers
    >= 0 (null only for ``area``, ``spot`` and ``other`` lights, which the fit
    does not model), an envmap's ``scale`` a finite number, ``to_world`` a
    finite 4×4 matrix and ``filename`` a string or null.
    """
    if not isinstance(lights, list):
        raise ValueError(f"{where}: expected a list of lights, got {type(lights).__name__}")
    need = {"directional": ("direction", "irradiance"), "point": ("position", "intensity"),
            "constant": ("radiance",), "envmap": ("filename", "scale", "to_world"),
            "spot": ("position", "direction", "intensity"), "area": ("shape",), "other": ()}
    for i, d in enumerate(lights):
        t = d.get("type") if isinstance(d, dict) else None
        if not isinstance(t, str) or t not in need:
            raise ValueError(f"{where}[{i}]: expected a dict with 'type' in {LIGHT_TYPES}")
        for k in need[t]:
            if k not in d:
                raise ValueError(f"{where}[{i}]: {t} light lacks {k!r}")
        for k, n in _VECTORS.items():
            if k in d and not _finite_vector(d[k], n):
                raise ValueError(f"{where}[{i}].{k}: expected {n} finite numbers")
        if "direction" in d and not np.linalg.norm(np.asarray(d["direction"], np.float64)) > 1e-12:
            raise ValueError(f"{where}[{i}].direction: must be a non-zero vector")
        for k in _COLOURS:
            if k not in d or (d[k] is None and t in ("area", "spot", "other")):
                continue
            if not _finite_vector(d[k], 3) or min(float(x) for x in d[k]) < 0:
                raise ValueError(f"{where}[{i}].{k}: expected 3 finite numbers >= 0 (linear RGB)")
        if t == "envmap":
            if d["filename"] is not None and not isinstance(d["filename"], str):
                raise ValueError(f"{where}[{i}].filename: expected a file name or null")
            if not _finite_vector([d["scale"]], 1):
                raise ValueError(f"{where}[{i}].scale: expected a finite number")
            m = d["to_world"]
            if not (isinstance(m, list) and len(m) == 4 and all(_finite_vector(r, 4) for r in m)):
                raise ValueError(f"{where}[{i}].to_world: expected a finite 4x4 matrix")
        for k in ("cutoff_angle", "beam_width"):
            if k in d and not _finite_vector([d[k]], 1):
                raise ValueError(f"{where}[{i}].{k}: expected a finite number of degrees")
    return lights


def write_lights(path, lights: list[dict]) -> Path:
    """Write ``lights`` to ``path`` as JSON (atomically)."""
    validate_lights(lights)
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(lights, indent=2) + "\n")
    return path


def read_lights(path) -> list[dict]:
    """Read and validate a ``lights.json``; errors name the file."""
    from .parsers.common import read_json

    path = Path(path)
    lights = read_json(path, list, "a JSON list of lights")
    return validate_lights(lights, where=str(path))


def light_to_mitsuba(light: dict, root=None) -> dict:
    """A ``mi.load_dict`` description of one light dict.

    Parameters
    ----------
    light : dict
        One entry of ``lights.json``.
    root : str or Path, optional
        Folder of ``lights.json`` (envmap files are relative to it).
    """
    import mitsuba as mi

    t = light.get("type")
    rgb = lambda v: {"type": "rgb", "value": [float(x) for x in v]}  # noqa: E731
    if t == "directional":
        return {"type": "directional", "direction": light["direction"], "irradiance": rgb(light["irradiance"])}
    if t == "point":
        return {"type": "point", "position": light["position"], "intensity": rgb(light["intensity"])}
    if t == "constant":
        return {"type": "constant", "radiance": rgb(light["radiance"])}
    if t == "envmap":
        if not light.get("filename"):
            raise ValueError("light: envmap entry has no image file")
        fname = Path(root) / light["filename"] if root is not None else Path(light["filename"])
        return {"type": "envmap", "filename": str(fname), "scale": float(light["scale"]),
                "to_world": mi.ScalarTransform4f(light["to_world"])}
    if t == "spot":
        o = np.asarray(light["position"])
        return {"type": "spot", "intensity": rgb(light["intensity"]),
                "cutoff_angle": light.get("cutoff_angle", 20.0), "beam_width": light.get("beam_width", 15.0),
                "to_world": mi.ScalarTransform4f().look_at(origin=o.tolist(),
                                                            target=(o + np.asarray(light["direction"])).tolist(),
                                                            up=[0, 1, 0] if abs(light["direction"][1]) < 0.99
                                                            else [1, 0, 0])}
    raise ValueError(f"light: type {t!r} cannot be rebuilt on its own (attached to a shape or unknown)")
