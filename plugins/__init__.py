"""Mitsuba plugins of npr-mi, one per file.

Every module in this package registers its plugin(s) at the bottom with
``mi.register_bsdf`` / ``mi.register_integrator`` (as Mitsuba's own
``ad/integrators/prb.py`` does).  Plugin classes derive from variant-specific
Mitsuba classes, so :func:`register_all` re-imports the modules after a
variant change.
"""
from __future__ import annotations

import importlib
import pkgutil
import sys

_registered_for: str | None = None


def plugin_modules() -> list[str]:
    """Names of the plugin modules in this package (sorted)."""
    return sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))


def register_all(reload: bool = False) -> None:
    """Import (or, after a variant change, re-import) every plugin module."""
    global _registered_for
    import mitsuba as mi

    if _registered_for == mi.variant() and not reload:
        return
    for name in plugin_modules():
        full = f"{__name__}.{name}"
        if full in sys.modules:
            importlib.reload(sys.modules[full])
        else:
            importlib.import_module(full)
    _registered_for = mi.variant()
