"""Small shared helpers: output checks, atomic writes, locks, stale temporaries, strict JSON, progress bars.

Every output of npr-mi goes through the same rules:

* :func:`check_output` refuses, *before any work*, an output that is one of
  the command's inputs (or lies inside an input folder, or — for a folder that
  gets replaced — holds an input), an output of the wrong kind (a folder where
  a file is written and the reverse), and a location that cannot be written;
* :func:`atomic_path` writes a file under a temporary name next to it and
  renames it on success, so a reader never sees a half-written file; a write
  that fails (full disk, read-only file system) raises :class:`OutputError`
  naming the output, not the temporary;
* temporaries are named ``.<name>.tmp-<pid>-<random>``: a later write of the
  same output removes those whose owner process is gone
  (:func:`remove_stale_temporaries`) and says so on stderr;
* :func:`output_lock` lets exactly one process at a time write an output;
* JSON is written strict (:func:`write_json`): a non-finite number becomes
  ``null`` and is reported, never a bare ``NaN``.
"""
from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import re
import sys
import tempfile
import time
from pathlib import Path

#: A temporary whose owner process is alive but which is older than this (seconds) is stale too
#: (the process id was reused).
STALE_AGE_S = 6 * 3600.0

#: errno values of a write that failed because of where it writes (not what).
_WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG, errno.EIO,
                 errno.ENOTDIR, errno.EISDIR}


class OutputError(ValueError):
    """An output that must not or cannot be written; the message names it."""


def quiet() -> bool:
    """True when progress bars are switched off (``--quiet`` or ``NPR_MI_QUIET=1``)."""
    return os.environ.get("NPR_MI_QUIET", "") not in ("", "0")


def progress(iterable=None, **kw):
    """A tqdm progress bar that honours ``--quiet``."""
    from tqdm.auto import tqdm

    kw.setdefault("disable", quiet())
    kw.setdefault("dynamic_ncols", True)
    return tqdm(iterable, **kw)


def note(msg: str) -> None:
    """Print one ``npr-mi: <msg>`` line on stderr (something the user should know, not an error)."""
    print(f"npr-mi: {msg}", file=sys.stderr, flush=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _reason(e: OSError) -> str:
    return e.strerror or str(e) or type(e).__name__


# ------------------------------------------------------------ output checks ---
def _resolve(p) -> Path:
    return Path(os.path.abspath(os.path.realpath(os.fspath(p))))


def _inside(a: Path, b: Path) -> bool:
    """True when resolved path ``a`` lies strictly inside resolved folder ``b``."""
    return a != b and b in a.parents


def _same(a, b) -> bool:
    ra, rb = _resolve(a), _resolve(b)
    if ra == rb:
        return True
    try:
        return os.path.samefile(a, b)  # hard links
    except OSError:
        return False


def _nearest_existing(p: Path) -> Path:
    p = Path(os.path.abspath(p))
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_writable(folder, name: str, path=None) -> None:
    """Raise :class:`OutputError` unless a file can be created in ``folder`` (or its nearest existing ancestor).

    Parameters
    ----------
    folder : path
        Where the output (or its temporary) will be created; it need not exist yet.
    name : str
        The argument, for the message (``--json``, ``OUT``...).
    path : path, optional
        The output itself, named in the message (default ``folder``).
    """
    shown = path if path is not None else folder
    anc = _nearest_existing(Path(folder))
    if not anc.is_dir():
        raise OutputError(f"{name} {shown}: cannot write here ({anc} is not a directory)")
    try:
        fd, probe = tempfile.mkstemp(prefix=".npr-mi-probe-", dir=anc)
    except OSError as e:
        raise OutputError(f"{name} {shown}: cannot write here ({_reason(e)})") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def check_output(path, name: str, inputs=(), folder: bool = False, replaces: bool = False) -> Path:
    """Check an output before any work is done; return it as a Path.

    Parameters
    ----------
    path : path
        The output file or folder.
    name : str
        Its argument (``--json``, ``OUT``, ``--out``...), named in every message.
    inputs : iterable of (label, path)
        The command's inputs (``("FIT", "fit.npz")``, ``("DATASET", "ds/")``...);
        None paths are skipped.
    folder : bool
        The output is a folder (else a file).
    replaces : bool
        A folder output that replaces the existing folder as a whole: it must
        not hold any input either.

    Raises
    ------
    OutputError
        The output is an input, lies inside an input folder (or holds an input
        for ``replaces``), is a folder where a file is written (or the
        reverse), or its location cannot be written.
    """
    p = Path(path)
    if not str(path):
        raise OutputError(f"{name}: empty path")
    rp = _resolve(p)
    for label, inp in inputs:
        if inp is None:
            continue
        ri = _resolve(inp)
        if _same(p, inp) if p.exists() and Path(inp).exists() else rp == ri:
            raise OutputError(f"{name} {p}: is the input {label} {inp}; refusing to overwrite an input")
        if _inside(rp, ri):
            raise OutputError(f"{name} {p}: lies inside the input {label} {inp}; write it elsewhere")
        if folder and replaces and _inside(ri, rp):
            raise OutputError(f"{name} {p}: holds the input {label} {inp}; write it elsewhere")
    if folder:
        if p.exists() and not p.is_dir():
            raise OutputError(f"{name} {p}: exists and is not a directory")
        check_writable(p if p.is_dir() and not replaces else p.parent, name, p)
    else:
        if p.is_dir():
            raise OutputError(f"{name} {p}: is a directory")
        check_writable(p.parent, name, p)
    return p


def check_max(name: str, value, hi, why: str = "") -> None:
    """Raise ``ValueError`` naming ``name`` when ``value > hi`` (an upper bound checked before allocating)."""
    if value > hi:
        extra = f" ({why})" if why else ""
        raise ValueError(f"{name}: at most {hi:g}{extra}, got {value:g}")


# -------------------------------------------------------------- interrupts ---
_INTERRUPT_REQUESTED = False


def request_interrupt() -> None:
    """Record that the user asked the run to stop (Ctrl-C): :func:`raise_if_interrupted`
    then refuses to publish an output.  ``npr_mi.cli`` calls it from its SIGINT handler."""
    global _INTERRUPT_REQUESTED
    _INTERRUPT_REQUESTED = True


def clear_interrupt() -> None:
    """Forget an earlier :func:`request_interrupt` (a new run starts)."""
    global _INTERRUPT_REQUESTED
    _INTERRUPT_REQUESTED = False


def raise_if_interrupted() -> None:
    """Raise KeyboardInterrupt when an interrupt was requested and not acted on.

    Called just before an output is renamed into place.  A KeyboardInterrupt can be lost on the
    way, e.g. when it is raised inside an object's destructor or a weak-reference callback
    (Python then reports it and goes on); checked here, such an interrupt still stops the run
    before it publishes anything.
    """
    if _INTERRUPT_REQUESTED:
        raise KeyboardInterrupt


# ------------------------------------------------------------- temporaries ---
#: (folder, name prefix) of every temporary this process may hold, and its output locks: what
#: :func:`remove_own_temporaries` clears when a run has to stop at once.
_TEMP_PLACES: set = set()
_LOCKS: set = set()


def temp_prefix(path) -> str:
    """The name prefix of this process's temporaries of ``path``: ``.<name>.tmp-<pid>-``."""
    p = Path(path)
    prefix = f".{p.name}.tmp-{os.getpid()}-"
    _TEMP_PLACES.add((p.parent, prefix))
    return prefix


def remove_own_temporaries() -> None:
    """Remove every temporary (:func:`temp_prefix`) and output lock this process holds.

    The last act of a run that must stop at once (see ``npr_mi.cli``): nothing half
    written stays behind, as when the run unwinds normally.
    """
    for folder, prefix in list(_TEMP_PLACES):
        try:
            entries = list(os.scandir(folder))
        except OSError:
            continue
        for e in entries:
            if e.name.startswith(prefix):
                _remove(Path(folder) / e.name)
    for lock in list(_LOCKS):
        _release_lock(lock)


def _release_lock(lock: Path) -> None:
    """Remove ``lock`` if this process holds it (its content is our pid)."""
    with contextlib.suppress(OSError):
        if lock.read_text().strip() == str(os.getpid()):
            lock.unlink()


def pid_alive(pid: int) -> bool:
    """True when a process ``pid`` exists."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove(p: Path) -> None:
    import shutil

    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def remove_stale_temporaries(path, max_age_s: float = STALE_AGE_S, say: bool = True) -> list[Path]:
    """Remove the temporaries of ``path`` left by processes that died (SIGKILL, power loss).

    Temporaries are the files and folders ``.<name>.tmp-<pid>-*`` and
    ``.<name>.old-<pid>*`` next to ``path``.  One is stale when its process
    ``pid`` no longer exists, or when it is older than ``max_age_s`` and not
    this process's.  Each removal is reported on stderr unless ``say`` is false.

    Returns
    -------
    list of Path
        The temporaries removed.
    """
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    pat = re.compile(rf"^\.{re.escape(p.name)}\.(?:tmp|old)-(\d+)(?:-.*)?$")
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return []
    removed = []
    now = time.time()
    for e in entries:
        m = pat.match(e.name)
        if not m:
            continue
        pid = int(m.group(1))
        if pid == os.getpid():
            continue
        try:
            age = now - e.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue
        if pid_alive(pid) and age < max_age_s:
            continue
        q = parent / e.name
        _remove(q)
        if not q.exists():
            removed.append(q)
            if say:
                note(f"removed {q}, a temporary left by an interrupted run (process {pid})")
    return removed


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary path next to ``path``; rename it onto ``path`` on success.

    Nothing is left behind on failure, so a reader never sees a half-written
    file.  Stale temporaries of ``path`` from interrupted runs are removed
    first.  A write that fails because of the location (full disk, read-only
    file system, no permission) raises :class:`OutputError` naming ``path``.
    """
    path = Path(path)
    suffix = suffix if suffix is not None else "".join(path.suffixes)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(path)
        fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path), suffix=suffix, dir=path.parent)
        os.close(fd)
    except OSError as e:
        raise OutputError(f"{path}: cannot write ({_reason(e)})") from None
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual file mode
        raise_if_interrupted()
        os.replace(tmp, path)
    except OSError as e:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if e.errno in _WRITE_ERRNOS:
            raise OutputError(f"{path}: cannot write ({_reason(e)})") from None
        raise
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def output_lock(path, name: str = "OUT"):
    """Hold ``.<name>.lock`` next to ``path`` while writing it: one writer at a time.

    The lock file is created with ``O_CREAT | O_EXCL`` and holds the owner's
    process id; a lock whose owner is gone is removed (and reported).

    Raises
    ------
    OutputError
        Another live process holds the lock.
    """
    p = Path(path)
    lock = p.parent / f".{p.name}.lock"
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                text = lock.read_text().strip()
                age = time.time() - lock.stat().st_mtime
            except FileNotFoundError:
                continue
            except OSError:
                text, age = "", 0.0
            pid = int(text) if text.isdigit() else 0
            if (pid and pid_alive(pid) and pid != os.getpid()) or (not pid and age < 60.0):
                who = f"process {pid}" if pid else "another process"
                raise OutputError(f"{name} {p}: {who} is writing it right now; try again when it is done")
            with contextlib.suppress(FileNotFoundError):
                lock.unlink()
            note(f"removed {lock}, a lock left by an interrupted run" + (f" (process {pid})" if pid else ""))
            continue
        except OSError as e:
            raise OutputError(f"{name} {p}: cannot write here ({_reason(e)})") from None
        with os.fdopen(fd, "w") as f:
            f.write(f"{os.getpid()}\n")
        break
    else:
        raise OutputError(f"{name} {p}: cannot take the lock {lock}")
    _LOCKS.add(lock)
    try:
        yield lock
    finally:
        _release_lock(lock)
        _LOCKS.discard(lock)


# -------------------------------------------------------------------- JSON ---
def finite_json(obj, where: str = ""):
    """``obj`` with every non-finite float replaced by None, and the keys where that happened.

    Returns
    -------
    (object, list of str)
        The cleaned copy (dicts, lists, tuples → lists, numpy scalars → Python
        numbers) and the dotted keys of the values set to None.
    """
    nulled: list[str] = []

    def walk(x, key):
        if isinstance(x, dict):
            return {k: walk(v, f"{key}.{k}" if key else str(k)) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [walk(v, f"{key}[{i}]") for i, v in enumerate(x)]
        if hasattr(x, "item") and callable(x.item) and getattr(x, "shape", None) == ():
            x = x.item()
        if isinstance(x, float) and not math.isfinite(x):
            nulled.append(key or "(value)")
            return None
        return x

    return walk(obj, where), nulled


def dumps_strict(obj, **kw) -> str:
    """``json.dumps`` that never writes NaN or Infinity (``allow_nan=False``); non-finite floats raise."""
    return json.dumps(obj, allow_nan=False, **kw)


def write_json(path, obj, indent: int = 2) -> list[str]:
    """Write ``obj`` as strict JSON, atomically; non-finite numbers become null.

    Returns
    -------
    list of str
        The keys whose values were not finite (written as null).
    """
    clean, nulled = finite_json(obj)
    text = dumps_strict(clean, indent=indent) + "\n"
    with atomic_path(path, suffix=".json") as tmp:
        Path(tmp).write_text(text)
    return nulled


def grid_text(resolution: int, grid=None, cube: str = "³", times: str = "×") -> str:
    """``128³`` for a cubic grid, ``80×126×128`` (X × Y × Z voxels) for one of the box's aspect."""
    if grid is None or len(set(int(n) for n in grid)) == 1:
        return f"{int(resolution)}{cube}"
    return times.join(str(int(n)) for n in grid)
