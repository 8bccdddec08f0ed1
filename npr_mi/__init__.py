"""npr-mi: non-photorealistic rendering of radiance fields with Mitsuba 3 and Dr.Jit.

Importing the package selects a Mitsuba variant (``llvm_ad_rgb`` unless the
environment variable ``NPR_MI_VARIANT`` names another, e.g. ``cuda_ad_rgb``)
and registers every plugin in :mod:`npr_mi.plugins` (the files of the
repository's ``plugins/`` folder) so that XML scenes can name
them.  :func:`set_variant` switches later and re-registers the plugins.

When the variant named by ``NPR_MI_VARIANT`` cannot be selected (unknown,
not an autodiff RGB variant, or a CUDA variant on a machine without a GPU),
the import still succeeds with no variant selected and :data:`variant_error`
holds the reason; :func:`set_variant` with a usable name recovers.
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

    Raises
    ------
    ValueError
        ``name`` is not a Mitsuba variant, has no autodiff, is not RGB, or
        cannot start on this machine (a CUDA variant without a GPU); the
        message names the variant.
    """
    global variant_error
    name = name or os.environ.get("NPR_MI_VARIANT") or DEFAULT_VARIANT
    usable = [v for v in mi.variants() if "_ad_" in v and v.endswith("_rgb")]
    if not isinstance(name, str) or name not in mi.variants():
        raise ValueError(
            f"variant: {name!r} is not available in this Mitsuba build "
            f"(npr-mi runs on: {', '.join(usable)})"
        )
    if "_ad_" not in name:
        raise ValueError(f"variant: {name!r} has no autodiff; use e.g. llvm_ad_rgb or cuda_ad_rgb")
    if not name.endswith("_rgb"):
        raise ValueError(f"variant: {name!r} is not an RGB variant (npr-mi shades RGB colour); "
                         f"use e.g. llvm_ad_rgb or cuda_ad_rgb")
    changed = mi.variant() != name
    if changed:
        try:
            mi.set_variant(name)
        except Exception as e:  # e.g. ImportError: a CUDA variant without a GPU / driver
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            backend = "a CUDA GPU and driver" if name.startswith("cuda") else "LLVM >= 16"
            raise ValueError(f"variant: {name!r} cannot run on this machine (it needs {backend}: {msg})") from None
    from . import plugins  # registers on import

    plugins.register_all(reload=changed)
    variant_error = None
    return name


#: Why the variant asked for at import (``$NPR_MI_VARIANT``) could not be selected, or None.
variant_error: ValueError | None = None
try:
    set_variant()
except ValueError as _e:
    variant_error = _e
