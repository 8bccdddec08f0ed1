"""Small shared helpers: atomic writes, progress bars."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


def quiet() -> bool:
    """True when progress bars are switched off (``--quiet`` or ``NPR_MI_QUIET=1``)."""
    return os.environ.get("NPR_MI_QUIET", "") not in ("", "0")


def progress(iterable=None, **kw):
    """A tqdm progress bar that honours ``--quiet``."""
    from tqdm.auto import tqdm

    kw.setdefault("disable", quiet())
    kw.setdefault("dynamic_ncols", True)
    return tqdm(iterable, **kw)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary path next to ``path``; rename it onto ``path`` on success.

    Nothing is left behind on failure, so a reader never sees a half-written file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = suffix if suffix is not None else "".join(path.suffixes)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual file mode
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
