"""npr-mi: non-photorealistic rendering of radiance fields with Mitsuba 3 and Dr.Jit.

Importing the package selects a Mitsuba variant (``llvm_ad_rgb`` unless the
environment variable ``NPR_MI_VARIANT`` names another, e.g. ``cuda_ad_rgb``)
and registers every plugin in :mod:`npr_mi.plugins` (the files of the
repository's ``plugins/`` folder) so that XML scenes can name
them.  :func:`set_variant` switches later and re-registers the plugins.
"""
from __future__ import annotations

import os

import mitsuba as mi

__version__ = "0.1.0"

DEFAULT_VARIANT = "llvm_ad_rgb"


def set_variant(name: str | None = None) -> str:
    """Select the Mitsuba variant ``name`` and (re-)register npr-mi's plugins.

    Parameters
    ----------
    name : str, optional
        A Mitsuba variant with autodiff and RGB colour (``llvm_ad_rgb``,
        ``cuda_ad_rgb``).  Defaults to ``$NPR_MI_VARIANT`` or ``llvm_ad_rgb``.

    Returns
    -------
    str
        The active variant.
    """
    name = name or os.environ.get("NPR_MI_VARIANT") or DEFAULT_VARIANT
    if name not in mi.variants():
        raise ValueError(
            f"variant: {name!r} is not available in this Mitsuba build "
            f"(available: {', '.join(mi.variants())})"
        )
    if "_ad_" not in name:
        raise ValueError(f"variant: {name!r} has no autodiff; use e.g. llvm_ad_rgb or cuda_ad_rgb")
    changed = mi.variant() != name
    if changed:
        mi.set_variant(name)
    from . import plugins  # registers on import

    plugins.register_all(reload=changed)
    return name


set_variant()
