"""Fitting a field to posed images: data adapter, losses, the loop, checkpoints, presets.

* :mod:`npr_mi.fit.config` — :class:`FitConfig`, the presets as one table;
* :mod:`npr_mi.fit.data` — :class:`FitData` (what a fit trains on) and the field box;
* :mod:`npr_mi.fit.hull` — the visual hull of the masks (initial σ, carving);
* :mod:`npr_mi.fit.params` — the parameter layout, stage-0 values, resampling, the fitted Field;
* :mod:`npr_mi.fit.losses` — one function per loss term;
* :mod:`npr_mi.fit.loop` — the stages and the public :func:`step`;
* :mod:`npr_mi.fit.checkpoint` — stage checkpoints (atomic, stale temporaries removed).
"""
from .config import PRESETS, FitConfig, LossWeights, preset  # noqa: F401
from .data import FitData, field_box, fit_data  # noqa: F401
from .loop import FitResult, fit, fit_field, step  # noqa: F401
