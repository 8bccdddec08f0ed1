"""Dr.Jit helpers shared by every kernel: safe normalisation and numpy uploads that keep kernels cached."""
from __future__ import annotations

import gc
from contextlib import contextmanager

import drjit as dr
import mitsuba as mi
import numpy as np


def aligned(a, dtype=None) -> np.ndarray:
    """A contiguous copy of ``a`` in 64-byte aligned memory (optionally cast to ``dtype``).

    On the LLVM backend Dr.Jit maps numpy memory without copying and compiles
    the alignment it finds (``align 64`` or ``align 1``) into the kernel, so
    arrays at arbitrary numpy addresses would compile a new kernel on almost
    every call.  Upload through this copy to keep one kernel from call to call.
    """
    a = np.asarray(a, dtype=dtype)
    out = _aligned_empty(a.shape, a.dtype)
    out[...] = a
    return out


def aligned_zeros(shape, dtype=np.float32) -> np.ndarray:
    """Zeros of ``shape`` in 64-byte aligned memory (see :func:`aligned`), to be filled in place."""
    out = _aligned_empty(shape, dtype)
    out.fill(0)
    return out


def _aligned_empty(shape, dtype) -> np.ndarray:
    """An uninitialised array of ``shape`` whose data starts on a 64-byte boundary."""
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape)) * dtype.itemsize
    buf = np.empty(nbytes + 64, np.uint8)
    off = (-buf.ctypes.data) % 64
    return buf[off:off + nbytes].view(dtype).reshape(shape)


def upload(a, cls=None, dtype=np.float32):
    """A Dr.Jit array of class ``cls`` holding numpy ``a`` (through :func:`aligned`).

    The one way numpy data enters a kernel.  ``cls`` is looked up at call time
    (variant-agnostic) and defaults to ``mi.Float``:

    * a flat class (``mi.Float``, ``mi.UInt32``, ``mi.Bool``, …) gets ``a`` flattened;
    * a 3-vector class (``mi.Point3f``, ``mi.Vector3f``, ``mi.Color3f``) gets
      ``a`` of shape (..., 3), one aligned component at a time;
    * ``mi.TensorXf`` keeps the shape of ``a``.

    Parameters
    ----------
    a : array_like
        The values (cast to ``dtype``).
    cls : Dr.Jit array type, optional
        The class to build (default ``mi.Float``).
    dtype : numpy dtype
        The element type of the upload (float32 for float classes, uint32 for
        ``mi.UInt32``, bool for ``mi.Bool``).
    """
    if dr.flag(dr.JitFlag.FreezingScope):  # a frozen function cannot record a host upload
        raise RuntimeError("upload: numpy data cannot enter a frozen function; pass it as an input "
                           "(see npr_mi.jit.constant)")
    cls = mi.Float if cls is None else cls
    a = np.asarray(a, dtype=dtype)
    if cls is mi.TensorXf:
        return cls(aligned(a))
    if dr.size_v(cls) == 3:
        if a.shape[-1:] != (3,):
            raise ValueError(f"upload: {cls.__name__} needs an array of shape (..., 3), got {a.shape}")
        a = a.reshape(-1, 3)
        return cls(*(upload(a[:, i], dr.value_t(cls), dtype) for i in range(3)))
    return cls(aligned(a.reshape(-1)))


class Frozen:
    """:func:`drjit.freeze` of ``fn`` (keyword arguments as there), called with Python's garbage
    collector paused.

    Dr.Jit aborts the process when memory it maps from numpy is released while a frozen function
    records (``enqueue_host_func(): this function cannot be recorded``), and a collection that
    runs then may free such arrays from unrelated garbage.  Paused, the garbage waits for the
    next collection outside.  ``n_recordings`` is the frozen function's.
    """

    def __init__(self, fn, **kw):
        self.fn = dr.freeze(fn, **kw)

    @property
    def n_recordings(self) -> int:
        return self.fn.n_recordings

    def __call__(self, *args, **kw):
        collect = gc.isenabled()
        gc.disable()
        try:
            return self.fn(*args, **kw)
        finally:
            if collect:
                gc.enable()


_CONSTANTS: dict = {}


def constant(key, make, cls=None, dtype=np.float32):
    """The upload of ``make()`` (an array, or a tuple of arrays), made once per ``key`` and variant.

    Kernels that run every step look their fixed tables up here rather than upload them
    anew; a frozen function (:func:`drjit.freeze`) must in any case receive them as inputs,
    which :func:`constants` provides.  ``cls`` and ``dtype`` are as in :func:`upload`.
    """
    k = (mi.variant(), key)
    hit = _CONSTANTS.get(k)
    if hit is None:
        a = make()
        hit = _CONSTANTS[k] = (tuple(upload(x, cls, dtype) for x in a) if isinstance(a, (tuple, list))
                               else upload(a, cls, dtype))
    return hit


def constants() -> dict:
    """The tables :func:`constant` holds for the current variant (the state a frozen step reads
    them from)."""
    v = mi.variant()
    return {k: t for k, t in _CONSTANTS.items() if k[0] == v}


#: Vectors whose largest component is below this are treated as zero.
TINY = 1e-20


def safe_normalize(v: mi.Vector3f, fallback=None) -> tuple[mi.Vector3f, mi.Bool]:
    """Normalise ``v``; where it is zero, tiny or not finite, return ``fallback`` (default 0).

    ``dr.normalize`` of a zero vector is NaN with an infinite gradient in
    Dr.Jit 1.5.  Here the vector is first rescaled by an exact power of two so
    that its largest component lies in [1, 2): neither huge (up to float max)
    nor tiny vectors over- or underflow ``|v|²``, in the values or in their
    derivatives.

    Returns
    -------
    n : mi.Vector3f
        Unit vectors (or the fallback).
    valid : mi.Bool
        Where ``v`` had a direction.
    """
    v = mi.Vector3f(v)
    m = dr.max(dr.abs(v))  # horizontal max over the three components
    valid = dr.isfinite(m) & (m > TINY) & dr.all(dr.isfinite(v))
    # exact power-of-two rescaling to max|w| in [1, 2): no division (a reciprocal of ~1e38
    # is denormal and may be flushed to zero) and no over/underflow of |w|², in the
    # values or their derivatives.  2^-e is applied as two normal halves.
    m_ok = dr.select(valid, m, 1.0)
    e = (dr.reinterpret_array(mi.UInt32, m_ok) >> 23) & 0xFF   # biased exponent, 1..254
    e = mi.Int32(e) - 127
    h1 = -(e >> 1)
    h2 = -e - h1
    s1 = dr.reinterpret_array(mi.Float, mi.UInt32(h1 + 127) << 23)
    s2 = dr.reinterpret_array(mi.Float, mi.UInt32(h2 + 127) << 23)
    w = dr.select(valid, v, mi.Vector3f(1.0, 0.0, 0.0)) * s1 * s2
    n = w * dr.rsqrt(dr.fmax(dr.squared_norm(w), 1.0))
    fb = mi.Vector3f(0.0) if fallback is None else mi.Vector3f(fallback)
    return dr.select(valid, n, fb), valid


def jit_kernels(fn) -> list[dict]:
    """Run ``fn()`` and return the JIT kernels it launched (Dr.Jit's kernel history; an entry's
    ``cache_hit`` is false for a kernel that had to be compiled).  The history flag is restored."""
    old = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # reading clears it
        fn()
        return list(dr.kernel_history((dr.KernelType.JIT,)))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, old)


@contextmanager
def local_scatter_reductions():
    """Within the block, Dr.Jit's scatter-reductions (and so the gradient scatters of gathers
    and texture lookups) use per-packet local reduction at every array size
    (``dr.set_expand_threshold(0)``; restored afterwards).

    Dr.Jit's default expands a small target array into one copy per thread and bakes its
    size into the kernel, so the same adjoint code over grids of another resolution compiles
    again; with local reductions it is one kernel for every resolution.  On the fit's grids
    (32³–128³, 2 threads) both modes run equally fast.
    """
    old = dr.expand_threshold()
    dr.set_expand_threshold(0)
    try:
        yield
    finally:
        dr.set_expand_threshold(old)


#: Keys at or above this share the last bucket of :func:`order_by_count`.
ORDER_BUCKETS = 1024


def order_by_count(count: mi.Float, buckets: int = ORDER_BUCKETS) -> mi.UInt32:
    """A permutation that puts the lanes in non-decreasing order of ``count``, on the device.

    A counting sort: a histogram of the integer part of ``count`` (clamped to
    ``[0, buckets - 1]``), its exclusive prefix sum, and one slot per lane drawn
    by an atomic counter.  Nothing is read back to the host, so the kernels that
    follow are traced while the ones before still run (a numpy ``argsort`` waits
    for them).  Lanes of one bucket keep the order the counter gives them: their
    input order on one thread, any order on several.

    Parameters
    ----------
    count : mi.Float
        Per-lane counts (e.g. samples per ray); negative and NaN values go to bucket 0.
    buckets : int
        Number of buckets; larger counts share the last one.

    Returns
    -------
    perm : mi.UInt32
        Lane indices: ``count[perm]`` is sorted (up to the clamping).
    """
    buckets = int(buckets)
    if buckets < 1:
        raise ValueError(f"buckets: expected >= 1, got {buckets}")
    key = mi.UInt32(dr.minimum(dr.fmax(mi.Float(count), 0.0), float(buckets - 1)))  # fmax: NaN -> 0
    n = dr.width(key)
    hist = dr.zeros(mi.UInt32, buckets)
    dr.scatter_reduce(dr.ReduceOp.Add, hist, mi.UInt32(1), key)
    start = dr.prefix_sum(hist)  # exclusive
    slot = dr.scatter_inc(dr.zeros(mi.UInt32, buckets), key)
    perm = dr.empty(mi.UInt32, n)
    dr.scatter(perm, dr.arange(mi.UInt32, n), dr.gather(mi.UInt32, start, key) + slot)
    return perm
