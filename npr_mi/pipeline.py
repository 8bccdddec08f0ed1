"""Content-keyed reuse of the slow stages: scene → dataset → fit.

A stage's output is reused when the *content* it was made from is unchanged,
and rebuilt when anything that decides it changed:

* dataset — :func:`dataset_key`: the scene XML text, every file it references
  (meshes, textures, environment maps, included XML, found recursively), the
  :class:`~npr_mi.data.dataset.DatasetConfig` settings and the dataset format
  version;
* fit — :func:`fit_key`: the dataset's content (:func:`dataset_hash`, every
  file of the folder), the :class:`~npr_mi.fit.config.FitConfig`, the seed,
  and the ``specular`` / ``hide_lights`` switches.

The key of a finished output is written next to it (``dataset.key.json``,
``fit.key.json``) after the output itself, with a stamp of the output (the
dataset's ``meta.json`` hash; the fit file's size and time): a key file whose
output was replaced or removed does not count.  A fit interrupted after a
stage resumes from its checkpoint when its key is unchanged, and starts over
when it is not.

Layout under ``out_root``::

    dataset/            the dataset (see npr_mi.data.dataset)
    dataset.key.json
    fit.npz             the fitted field
    fit.key.json

Example
-------
>>> from npr_mi.pipeline import ensure_dataset, ensure_fit        # doctest: +SKIP
>>> ds = ensure_dataset("scenes/spot.xml", "out/demo")            # doctest: +SKIP
>>> ft = ensure_fit(ds.path, "default", "out/demo")               # doctest: +SKIP
>>> ds.reused, ft.reused                                          # doctest: +SKIP
(True, True)
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass
from pathlib import Path

from .utils import atomic_path

#: Version of the keys: bump it when what a key covers changes.
KEY_VERSION = 2
DATASET_DIR = "dataset"
DATASET_KEY = "dataset.key.json"
FIT_FILE = "fit.npz"
FIT_KEY = "fit.key.json"


@dataclass
class Stage:
    """An output of :func:`ensure_dataset` / :func:`ensure_fit`.

    Attributes
    ----------
    path : Path
        The dataset folder or the fit file.
    key : str
        Its content key (hex SHA-256).
    reused : bool
        True when an existing output with the same key was kept.
    """

    path: Path
    key: str
    reused: bool


# ------------------------------------------------------------------ hashing ---
def _sha256_file(path: Path, h=None):
    own = h is None
    h = h or hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest() if own else h


_VAR = re.compile(r"\$(\w+)")


def _substitute(value: str, defaults: dict) -> str:
    return _VAR.sub(lambda m: str(defaults.get(m.group(1), m.group(0))), value)


def _references(xml_path: Path, seen: set) -> list[Path]:
    """Files referenced by a Mitsuba XML file (recursively through ``<include>``)."""
    try:
        root = ET.parse(xml_path).getroot()
    except ET.ParseError as e:
        raise ValueError(f"{xml_path}: not a valid XML scene ({e})") from None
    defaults = {el.get("name"): el.get("value") for el in root.iter("default") if el.get("name")}
    base = xml_path.parent
    found = []
    for el in root.iter():
        candidates = []
        if el.get("filename") is not None:  # <include filename=...>, <spectrum filename=...>
            candidates.append((el.get("filename"), True))
        if el.tag == "string" and el.get("value") is not None:
            candidates.append((el.get("value"), el.get("name") == "filename"))
        for raw, required in candidates:
            value = _substitute(raw, defaults)
            p = Path(value)
            p = p if p.is_absolute() else base / p
            if p.is_file():
                rp = p.resolve()
                if rp in seen:
                    continue
                seen.add(rp)
                found.append(rp)
                if el.tag == "include" or rp.suffix.lower() == ".xml":
                    found += _references(rp, seen)
            elif required:
                raise FileNotFoundError(f"{xml_path}: references {value!r}, which is not a file "
                                        f"(looked for {p})")
    return found


def scene_files(scene_xml) -> list[Path]:
    """The scene file and every file it references (resolved paths, scene first).

    References are ``<string name="filename">`` values (and any other string
    value naming an existing file), ``filename`` attributes and ``<include>``
    files, relative to the referring file; ``$name`` is replaced by the
    scene's ``<default name=... value=...>``.

    Raises
    ------
    FileNotFoundError
        The scene, or a file it names as ``filename``, does not exist.
    ValueError
        The scene is not valid XML.
    """
    p = Path(scene_xml)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such scene file")
    rp = p.resolve()
    return [rp] + _references(rp, {rp})


def _settings_dict(settings) -> dict:
    from .data.dataset import DatasetConfig

    if settings is None:
        settings = DatasetConfig()
    elif isinstance(settings, dict):
        try:
            settings = DatasetConfig(**settings)
        except TypeError as e:
            raise ValueError(f"settings: {e}") from None
    if not isinstance(settings, DatasetConfig):
        raise ValueError(f"settings: expected a DatasetConfig or a dict, got {type(settings).__name__}")
    return asdict(settings.validate())


def dataset_key(scene_xml, settings=None, lines: bool = True) -> str:
    """Content key of the dataset of ``scene_xml`` made with ``settings``.

    Parameters
    ----------
    scene_xml : path
        Mitsuba XML scene.
    settings : DatasetConfig or dict, optional
        Dataset settings (default ``DatasetConfig()``).
    lines : bool
        Whether the dataset holds ground-truth line maps.

    Returns
    -------
    str
        Hex SHA-256 of the XML text, the bytes of every referenced file (with
        its path relative to the scene), the settings and the dataset format
        version.  Moving the scene folder keeps the key; editing any byte of
        the scene or its files, or any setting, changes it.
    """
    from .data.dataset import FORMAT, VERSION

    files = scene_files(scene_xml)
    root = files[0].parent
    h = hashlib.sha256()
    head = {"key_version": KEY_VERSION, "format": FORMAT, "version": VERSION,
            "settings": _settings_dict(settings), "lines": bool(lines)}
    h.update(json.dumps(head, sort_keys=True).encode())
    for f in files:
        rel = os.path.relpath(f, root)
        h.update(b"\0file\0" + rel.encode() + b"\0")
        _sha256_file(f, h)
    return h.hexdigest()


def dataset_hash(dataset_dir) -> str:
    """Hex SHA-256 of a dataset folder's content: every file's relative path and bytes.

    Hidden files and folders (names starting with ``.``, e.g. temporary files)
    are left out.
    """
    root = Path(dataset_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such dataset folder")
    h = hashlib.sha256()
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in sorted(filenames):
            if name.startswith("."):
                continue
            p = Path(dirpath) / name
            h.update(b"\0file\0" + p.relative_to(root).as_posix().encode() + b"\0")
            _sha256_file(p, h)
    return h.hexdigest()


def _fit_config(preset, config):
    from .fit.config import FitConfig, preset as make_preset

    if config is not None:
        if not isinstance(config, FitConfig):
            raise ValueError(f"config: expected a FitConfig, got {type(config).__name__}")
        return config
    if isinstance(preset, FitConfig):
        return preset
    return make_preset(preset)


def fit_key(dataset_dir, preset="default", config=None, seed: int = 0, specular=None,
            hide_lights: bool = False) -> str:
    """Content key of the fit of ``dataset_dir``: dataset content + fit config + seed + switches.

    ``preset`` is a preset name or a :class:`~npr_mi.fit.config.FitConfig`;
    ``config`` (a FitConfig) overrides it.
    """
    from .fit.checkpoint import CHECKPOINT_VERSION

    cfg = _fit_config(preset, config)
    head = {"key_version": KEY_VERSION, "dataset": dataset_hash(dataset_dir), "config": cfg.to_dict(),
            "seed": int(seed), "specular": specular if specular is None else bool(specular),
            "hide_lights": bool(hide_lights), "checkpoint_version": CHECKPOINT_VERSION}
    return hashlib.sha256(json.dumps(head, sort_keys=True).encode()).hexdigest()


# ------------------------------------------------------------------- stamps ---
def _read_key(path: Path) -> dict:
    try:
        d = json.loads(path.read_text())
        return d if isinstance(d, dict) else {}
    except (OSError, ValueError):
        return {}


def _write_key(path: Path, record: dict) -> None:
    with atomic_path(path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(record, indent=2, sort_keys=True, allow_nan=False) + "\n")


def _up_to_date(key_file: Path, key: str, stamp) -> bool:
    """True when ``key_file`` records ``key`` for an output whose current stamp is ``stamp``."""
    rec = _read_key(key_file)
    return stamp is not None and rec.get("key") == key and rec.get("stamp") == stamp


def _dataset_stamp(ds: Path) -> str | None:
    meta = ds / "meta.json"
    if not meta.is_file() or not all((ds / f"transforms_{s}.json").is_file() for s in ("train", "test")):
        return None
    return _sha256_file(meta)


def _file_stamp(p: Path) -> list | None:
    try:
        st = p.stat()
    except OSError:
        return None
    return [st.st_size, st.st_mtime_ns]


# ------------------------------------------------------------------- stages ---
def ensure_dataset(scene, out_root, settings=None, lines: bool = True, force: bool = False) -> Stage:
    """The dataset of ``scene`` under ``out_root/dataset``: reused when its key matches, else rendered.

    Parameters
    ----------
    scene : path
        Mitsuba XML scene.
    out_root : path
        Folder of the pipeline's outputs (created if needed).
    settings : DatasetConfig or dict, optional
        Dataset settings (default ``DatasetConfig()``).
    lines : bool
        Render the ground-truth line maps.
    force : bool
        Render even when the key matches.

    Returns
    -------
    Stage
        ``path`` (the dataset folder), ``key``, ``reused``.

    Raises
    ------
    FileNotFoundError, ValueError
        A missing or invalid scene or referenced file, bad settings, an
        ``out_root`` that is not a folder, or an ``out_root/dataset`` that
        holds something other than an npr-mi dataset (never overwritten).
    """
    from .data.dataset import DatasetConfig, FORMAT, make_dataset

    root = Path(out_root)
    if root.exists() and not root.is_dir():
        raise ValueError(f"out_root: {root} exists and is not a directory")
    cfg = DatasetConfig(**_settings_dict(settings))
    key = dataset_key(scene, cfg, lines=lines)
    ds = root / DATASET_DIR
    kf = root / DATASET_KEY
    if not force and _up_to_date(kf, key, _dataset_stamp(ds)):
        return Stage(ds, key, True)
    if ds.exists():
        if not ds.is_dir():
            raise ValueError(f"{ds}: exists and is not a directory")
        if any(ds.iterdir()):
            try:
                ours = json.loads((ds / "meta.json").read_text()).get("format") == FORMAT
            except (OSError, ValueError, AttributeError):
                ours = False
            if not ours:
                raise ValueError(f"{ds}: exists and is not an npr-mi dataset (not replacing it)")
    if kf.exists():
        kf.unlink()
    make_dataset(scene, ds, cfg, overwrite=True, lines=lines)
    _write_key(kf, {"key": key, "stamp": _dataset_stamp(ds), "scene": str(Path(scene).resolve()),
                    "files": [str(f) for f in scene_files(scene)], "settings": asdict(cfg),
                    "lines": bool(lines)})
    return Stage(ds, key, False)


def ensure_fit(dataset_dir, preset="default", out_root=None, config=None, seed: int = 0,
               specular=None, hide_lights: bool = False, force: bool = False) -> Stage:
    """The fit of ``dataset_dir`` at ``out_root/fit.npz``: reused when its key matches, else fitted.

    Parameters
    ----------
    dataset_dir : path
        Dataset folder.
    preset : str or FitConfig
        Fit preset name (``fast``, ``default``, ``quality``) or a config.
    out_root : path, optional
        Folder of the outputs; default: the dataset folder's parent.
    config : FitConfig, optional
        Overrides ``preset``.
    seed : int
        Seed of the fit's ray batches.
    specular : bool, optional
        Force the specular lobe on or off (default: the config and dataset decide).
    hide_lights : bool
        Ignore the dataset's lights (estimate an environment).
    force : bool
        Fit even when the key matches.

    Returns
    -------
    Stage
        ``path`` (the fit file), ``key``, ``reused``.

    A fit interrupted after a stage leaves its checkpoint
    (``fit.npz.ckpt.npz``): a later call with the same key resumes from it,
    one with another key discards it.
    """
    from .fit import fit
    from .fit.checkpoint import checkpoint_path

    ds = Path(dataset_dir)
    if not ds.is_dir():
        raise FileNotFoundError(f"dataset_dir: {ds}: no such dataset folder")
    if not (ds / "transforms_train.json").is_file():
        raise ValueError(f"dataset_dir: {ds}: no transforms_train.json")
    root = Path(out_root) if out_root is not None else ds.parent
    if root.exists() and not root.is_dir():
        raise ValueError(f"out_root: {root} exists and is not a directory")
    cfg = _fit_config(preset, config)
    key = fit_key(ds, cfg, seed=seed, specular=specular, hide_lights=hide_lights)
    out = root / FIT_FILE
    kf = root / FIT_KEY
    if not force and _up_to_date(kf, key, _file_stamp(out)):
        return Stage(out, key, True)
    if kf.exists():
        kf.unlink()
    root.mkdir(parents=True, exist_ok=True)
    ck = checkpoint_path(out)
    ck_key = ck.with_name(ck.name + ".key")
    resume = False
    if ck.exists():
        try:
            resume = not force and ck_key.read_text().strip() == key
        except OSError:
            resume = False
        if not resume:
            ck.unlink()
    with atomic_path(ck_key, suffix=".key") as tmp:
        tmp.write_text(key + "\n")
    fit(ds, out, preset=cfg.preset, config=cfg, seed=seed, specular=specular,
        hide_lights=hide_lights, resume=resume)
    _write_key(kf, {"key": key, "stamp": _file_stamp(out), "dataset": str(ds.resolve()),
                    "config": cfg.to_dict(), "seed": int(seed), "specular": specular,
                    "hide_lights": bool(hide_lights)})
    if ck_key.exists():
        ck_key.unlink()
    return Stage(out, key, False)
