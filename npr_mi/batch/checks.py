"""The checks of a job file's values: each failure is one :class:`JobError` naming the file and the key."""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class JobError(ValueError):
    """A job file that cannot be run; the message names the file and the key."""


class _Check:
    """Raises :class:`JobError` with the job file and a dotted key in front of the message."""

    def __init__(self, path):
        self.file = str(path)

    def fail(self, where: str, msg: str):
        raise JobError(f"{self.file}: {where}: {msg}" if where else f"{self.file}: {msg}")

    def table(self, where, value, known) -> dict:
        if not isinstance(value, dict):
            self.fail(where, f"expected a table, got {_shown(value)}")
        for k in value:
            if k not in known:
                self.fail(f"{where}.{k}" if where else k, f"unknown key (known: {', '.join(known)})")
        return value

    def mapping(self, where, value) -> dict:
        if not isinstance(value, dict):
            self.fail(where, f"expected a table, got {_shown(value)}")
        return dict(value)

    def integer(self, where, value, lo, hi=None) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(where, f"expected an integer, got {_shown(value)}")
        if value < lo or (hi is not None and value > hi):
            self.fail(where, f"expected an integer in [{lo}, {hi}], got {value}" if hi is not None
                      else f"must be >= {lo}, got {value}")
        return value

    def number(self, where, value) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(where, f"expected a finite number, got {_shown(value)}")
        return float(value)

    def string(self, where, value) -> str:
        if not isinstance(value, str) or not value.strip():
            self.fail(where, f"expected a non-empty string, got {_shown(value)}")
        return value.strip()

    def boolean(self, where, value) -> bool:
        if not isinstance(value, bool):
            self.fail(where, f"expected true or false, got {_shown(value)}")
        return value

    def name(self, where, value) -> str:
        value = self.string(where, value)
        if not _NAME.match(value) or len(value) > 64:
            self.fail(where, f"expected a name of letters, digits, '_', '.', '-' (at most 64), got {value!r}")
        return value

    def wrap(self, where, fn, *a, **kw):
        """``fn(*a, **kw)``, with a ``ValueError``/``TypeError`` turned into a JobError at ``where``."""
        try:
            return fn(*a, **kw)
        except (ValueError, TypeError) as e:
            self.fail(where, str(e).splitlines()[0] if str(e) else type(e).__name__)


def _shown(v) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _relative(base: Path, p: str) -> Path:
    q = Path(os.path.expanduser(p))
    return (q if q.is_absolute() else base / q).resolve()


