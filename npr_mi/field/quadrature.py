"""The emission–absorption quadrature: one sample lattice and one compositing rule for every march.

Both the AOV march (:func:`npr_mi.field.march.march`) and the fitting integrator
(``plugins/field_fit.py``) integrate ``L = ∫ T(t) σ(t) c(t) dt + T(t₁) L_bg`` with:

* the ray clipped to the field's box, ``[t₀, t₁]`` (:func:`npr_mi.field.grid.ray_box`);
* ``n = max(1, ⌈(t₁ − t₀) / step − ε⌉)`` equal segments of length
  ``δ = (t₁ − t₀) / n ≤ step·(1 + ε/n)`` (:func:`segments`, ε = :data:`SEGMENT_SLACK`), so a
  step larger than the box still gives one segment, the segments tile the chord exactly, and a
  chord of a whole number of steps does not get one segment more or less as rounding falls;
* segment ``k`` read at ``t₀ + (k + ξ)·δ`` (:func:`sample_distance`; ξ = ½ for
  midpoints or one random offset per ray) and treated as homogeneous:
  ``αₖ = 1 − exp(−σₖδ)``, ``wₖ = Tₖ·αₖ``, ``Tₖ₊₁ = Tₖ·exp(−σₖδ)`` (:func:`absorb`);
* marching stops once ``T < T_MIN`` or after the last segment.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

#: Rays stop once their transmittance drops below this.
T_MIN = 1e-3

#: Chords up to this many steps longer than a whole number of steps keep that number of
#: segments: a chord of exactly ``m`` steps (an axis-aligned ray through a box of whole voxels at
#: a one-voxel step) would otherwise get ``m`` or ``m + 1`` segments as rounding falls, and the
#: same scene at another scale or offset another quadrature.
SEGMENT_SLACK = 1e-3

#: Largest offset of a sample inside its segment (keeps the sample inside the segment).
MAX_OFFSET = 0.999999


def segments(t0: mi.Float, t1: mi.Float, hit: mi.Bool, step) -> tuple[mi.Float, mi.Float]:
    """Segment count ``n`` and length ``δ`` of the chords ``[t0, t1]`` (0 and 0 where not ``hit``).

    ``step`` (a Python float or ``mi.Float``) is the longest segment; pass a Python float
    through ``dr.opaque`` to keep it out of the compiled kernel.
    """
    chord = dr.fmax(t1 - t0, 0.0)
    n = dr.select(hit & (chord > 0), dr.maximum(dr.ceil(chord / step - SEGMENT_SLACK), 1.0), 0.0)
    delta = dr.select(n > 0, chord / dr.maximum(n, 1.0), 0.0)
    return n, delta


def sample_offset(offset) -> mi.Float:
    """The in-segment position ξ of the samples, clipped to ``[0, MAX_OFFSET]``."""
    return dr.clip(mi.Float(offset), 0.0, MAX_OFFSET)


def sample_distance(t0: mi.Float, k: mi.Float, offset: mi.Float, delta: mi.Float) -> mi.Float:
    """Distance along the ray of the sample of segment ``k``: ``t₀ + (k + ξ)·δ``."""
    return dr.fma(k + offset, delta, t0)


def absorb(T: mi.Float, sigma: mi.Float, delta: mi.Float) -> tuple[mi.Float, mi.Float]:
    """Compositing weight ``w = T·(1 − e^{−σδ})`` of a homogeneous segment and its transmittance ``e^{−σδ}``."""
    tr = dr.exp(-sigma * delta)
    return T * (1.0 - tr), tr
