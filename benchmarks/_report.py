"""What the benchmarks share: a printed table that is also kept as markdown next to its JSON."""
from __future__ import annotations

import contextlib
import io
from pathlib import Path


def print_and_save(print_fn, result, md_path) -> str:
    """Run ``print_fn(result)``, echo what it printed, and write the same text to ``md_path``
    (atomically).  Returns the text."""
    from npr_mi.utils import atomic_path

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        print_fn(result)
    text = buf.getvalue()
    print(text, end="")
    with atomic_path(Path(md_path), suffix=".md") as tmp:
        Path(tmp).write_text(text)
    return text
