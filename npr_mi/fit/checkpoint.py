"""Stage checkpoints of a fit: one ``.npz`` next to the output, written atomically.

A checkpoint holds the parameters (numpy) after a finished stage and a JSON
header (format version, stage, config, seed, dataset digest, per-stage stats).
It is written through :func:`npr_mi.utils.atomic_path` (a temporary file named
after the writing process, then a rename), so a reader never sees half a file.
A process killed while writing (SIGKILL) leaves its temporary behind:
:func:`remove_stale_temporaries` deletes those whose writer is no longer running
(or that are old) before a fit starts, and says so on stderr.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import utils

#: Version of the checkpoint layout (a checkpoint of another version is refused).
CHECKPOINT_VERSION = 2


def checkpoint_path(out_path) -> Path:
    """Where the stage checkpoints of a fit writing ``out_path`` live."""
    p = Path(out_path)
    return p.with_name(p.name + ".ckpt.npz")


def remove_stale_temporaries(path) -> list[Path]:
    """Delete the temporaries of checkpoint ``path`` left by killed fits, one stderr line each.

    See :func:`npr_mi.utils.remove_stale_temporaries` (writer process gone, or old).
    """
    return utils.remove_stale_temporaries(path)


def save_checkpoint(path, stage: int, params: dict, config: dict, seed: int, digest: str,
                    stats: list) -> Path:
    """Write the checkpoint of finished ``stage`` atomically (temporary file, then rename)."""
    path = Path(path)
    header = {"version": CHECKPOINT_VERSION, "stage": int(stage), "config": config,
              "seed": int(seed), "digest": digest, "stats": stats}
    with utils.atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, header=np.frombuffer(json.dumps(header).encode(), np.uint8),
                     **{f"p_{k}": v for k, v in params.items()})
    return path


def load_checkpoint(path) -> tuple[dict, dict]:
    """``(header, params)`` of a checkpoint; ``ValueError`` naming the file if it is unreadable."""
    path = Path(path)
    try:
        with np.load(path) as z:
            header = json.loads(bytes(z["header"]).decode())
            params = {k[2:]: z[k] for k in z.files if k.startswith("p_")}
    except Exception as e:  # noqa: BLE001  (zip/json/key errors of a damaged file)
        raise ValueError(f"checkpoint {path}: unreadable ({type(e).__name__})") from None
    if not isinstance(header, dict) or header.get("version") != CHECKPOINT_VERSION:
        v = header.get("version") if isinstance(header, dict) else None
        raise ValueError(f"checkpoint {path}: version {v} (expected {CHECKPOINT_VERSION})")
    return header, params
