"""The sparse surface band: a fine grid that exists only in the bricks around the surface.

A :class:`Band` refines a field's dense grids on a lattice ``factor`` times finer
(``shape``, (Zf, Yf, Xf) lattice points at the fine voxel centres), but stores that
lattice only in *bricks* of ``B³`` lattice cells: the cells around the occupied shell.
Everywhere else the dense grid answers.  Memory grows with the surface area, not with
the volume: a 256³ band around an object holds ~5 % of the dense 256³ lattice.

Layout
------
``index`` (Zb, Yb, Xb) int32
    The slot of each brick (``-1``: not in the band).  Brick ``b`` covers the lattice
    cells ``b·B … b·B + B − 1`` along each axis, so a point whose trilinear stencil starts
    at lattice point ``i`` lies in brick ``i // B``.
atlas (per grid) ``(Tz·(B+1), Ty·(B+1), Tx·(B+1), C)`` float32
    Slot ``s`` is the tile ``(s // (Tx·Ty), s // Tx mod Ty, s mod Tx)`` of ``(B+1)³``
    texels: the brick's lattice points ``b·B … b·B + B`` along each axis.  Its last
    layer repeats the first layer of the next brick (or, where that brick is not in the
    band, the dense grid's value there), so every lookup in a brick reads its own tile:
    one index gather and one trilinear texture lookup, with no seams.

A texel that repeats another brick's texel is a copy: :meth:`Band.owner` maps each
texel to the texel it copies, so an optimiser sums the gradients of the copies onto
their owner and keeps them equal (:func:`consolidate`).  Texels of bricks not in the
band (``owner == -1``) hold the dense grid's value and stay fixed.

What the atlases mean is the field's (:class:`~npr_mi.field.grid.Field`): σ's atlas is a
residual added to the dense σ, the albedo and normal atlases replace the dense grids.

Lookups (:meth:`Band.locate`) are in texture coordinates ``u ∈ [0, 1]³`` of the box,
with the dense textures' conventions: voxel centres at ``(i + ½) / N``, clamped at the
border.  The gradient of a band grid comes from the same eight texels as its value.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field as dc_field

import drjit as dr
import mitsuba as mi
import numpy as np

from ..jit import upload

#: Texel maps of the last few band layouts (:meth:`Band._texel_maps`), by shape, brick and index.
_MAPS: dict = {}

#: Lattice cells per brick side (a brick is ``BRICK³`` cells; its tile ``(BRICK + 1)³`` texels).
BRICK = 8

#: Grids a band may refine, with their channel counts.
BAND_GRIDS = {"sigma": 1, "albedo": 3, "normal": 3}


def fine_shape(coarse_shape, factor: int) -> tuple[int, int, int]:
    """(Zf, Yf, Xf) of the lattice ``factor`` times finer than a (Z, Y, X) grid."""
    if int(factor) != factor or factor < 1:
        raise ValueError(f"factor: must be an integer >= 1, got {factor}")
    return tuple(int(n) * int(factor) for n in coarse_shape)


def brick_grid_shape(shape, brick: int = BRICK) -> tuple[int, int, int]:
    """(Zb, Yb, Xb): bricks per axis of a lattice of ``shape`` points (``shape − 1`` cells)."""
    return tuple(max(1, -(-(int(n) - 1) // int(brick))) for n in shape)


@dataclass
class Band:
    """Bricks of a fine lattice and the atlases of the grids they refine.

    Parameters
    ----------
    index : (Zb, Yb, Xb) int array
        Slot of each brick, ``-1`` where the brick is not in the band; slots run
        ``0 … M − 1``.
    shape : (3,) ints
        (Zf, Yf, Xf) lattice points (the fine voxel centres of the box).
    grids : dict
        Grid name (``sigma``, ``albedo``, ``normal``) → atlas
        ``(Tz·(B+1), Ty·(B+1), Tx·(B+1), C)`` float32 (see the module docstring).
    brick : int
        Lattice cells per brick side ``B``.
    """

    index: np.ndarray
    shape: tuple
    grids: dict = dc_field(default_factory=dict)
    brick: int = BRICK

    def __post_init__(self):
        self.index = np.asarray(self.index, np.int32)
        self.shape = tuple(int(n) for n in self.shape)
        self.brick = int(self.brick)
        if len(self.shape) != 3 or min(self.shape) < 2:
            raise ValueError(f"band shape: expected three sizes >= 2, got {self.shape}")
        if self.brick < 1:
            raise ValueError(f"band brick: must be >= 1, got {self.brick}")
        if self.index.shape != brick_grid_shape(self.shape, self.brick):
            raise ValueError(f"band index: expected shape {brick_grid_shape(self.shape, self.brick)}, "
                             f"got {self.index.shape}")
        slots = self.index[self.index >= 0]
        if slots.size and not np.array_equal(np.sort(slots), np.arange(slots.size)):
            raise ValueError("band index: slots must run 0 .. M-1 once each")
        self.grids = {k: np.asarray(v, np.float32) for k, v in dict(self.grids).items()}
        for k, v in self.grids.items():
            if k not in BAND_GRIDS:
                raise ValueError(f"band grid: unknown name {k!r} (expected one of {', '.join(BAND_GRIDS)})")
            want = self.atlas_shape(BAND_GRIDS[k])
            if v.shape != want:
                raise ValueError(f"band {k}: expected an atlas of shape {want}, got {v.shape}")
        self._maps = None

    # --- sizes ------------------------------------------------------------
    @property
    def count(self) -> int:
        """Bricks in the band (M)."""
        return int((self.index >= 0).sum())

    @property
    def tiles(self) -> tuple[int, int, int]:
        """(Tz, Ty, Tx): the atlas's tiles per axis."""
        m = max(1, self.count)
        t = max(1, int(np.ceil(m ** (1.0 / 3.0) - 1e-9)))
        while t * t * t < m:
            t += 1
        tz = -(-m // (t * t))
        return (tz, t, t)

    def atlas_shape(self, channels: int) -> tuple[int, int, int, int]:
        e = self.brick + 1
        tz, ty, tx = self.tiles
        return (tz * e, ty * e, tx * e, int(channels))

    @property
    def fraction(self) -> float:
        """Share of the fine lattice's cells inside the band."""
        return self.count * self.brick ** 3 / float(np.prod([n - 1 for n in self.shape]))

    def nbytes(self) -> int:
        return int(sum(v.nbytes for v in self.grids.values()) + self.index.nbytes)

    # --- texel maps (numpy) -------------------------------------------------
    def _texel_maps(self):
        """Per atlas texel: its lattice point (flat, clamped), its owner texel (flat, −1: fixed)
        and whether it belongs to a brick of the band."""
        if self._maps is not None:
            return self._maps
        key = (self.shape, self.brick, hashlib.blake2b(self.index.tobytes(), digest_size=16).digest())
        hit = _MAPS.get(key)
        if hit is not None:  # another Band of the same layout (the fit makes one per use)
            self._maps = hit
            return hit
        e, B = self.brick + 1, self.brick
        Z, Y, X = self.shape
        A = self.atlas_shape(1)[:3]
        lattice = np.zeros(A, np.int64)
        owner = np.full(A, -1, np.int64)
        valid = np.zeros(A, bool)
        bricks = np.argwhere(self.index >= 0)
        slots = self.index[self.index >= 0]
        if len(slots):
            bricks = bricks[np.argsort(slots)]
            M = len(bricks)
            loc = np.arange(e)
            lz, ly, lx = (a.ravel() for a in np.meshgrid(loc, loc, loc, indexing="ij"))  # (e³,)
            p = [np.minimum(bricks[:, a:a + 1] * B + l[None, :], n - 1)
                 for a, l, n in zip(range(3), (lz, ly, lx), (Z, Y, X))]  # (M, e³) each
            t = self.tile_of(np.arange(M))
            a_idx = [t[a][:, None] * e + l[None, :] for a, l in zip(range(3), (lz, ly, lx))]
            flat = (a_idx[0] * A[1] + a_idx[1]) * A[2] + a_idx[2]
            lattice.ravel()[flat] = (p[0] * Y + p[1]) * X + p[2]
            valid.ravel()[flat] = True
            ob = [np.minimum(pa // B, nb - 1) for pa, nb in zip(p, self.index.shape)]
            oslot = self.index[ob[0], ob[1], ob[2]]
            ot = self.tile_of(np.maximum(oslot, 0))
            o_idx = [ot[a] * e + (p[a] - ob[a] * B) for a in range(3)]
            own = (o_idx[0] * A[1] + o_idx[1]) * A[2] + o_idx[2]
            owner.ravel()[flat] = np.where(oslot >= 0, own, -1)
        maps = tuple(a.ravel() for a in (lattice, owner, valid))
        for a in maps:
            a.setflags(write=False)  # shared by every Band of this layout
        if len(_MAPS) >= 4:
            _MAPS.pop(next(iter(_MAPS)))
        self._maps = _MAPS[key] = maps
        return maps

    def texel_coords(self) -> tuple[np.ndarray, np.ndarray]:
        """Texture coordinates (x, y, z) in [0, 1]³ of every atlas texel's lattice point, flat
        (n, 3), and whether the texel belongs to a brick of the band."""
        lattice, _, valid = self._texel_maps()
        Z, Y, X = self.shape
        z, r = np.divmod(lattice, Y * X)
        y, x = np.divmod(r, X)
        u = np.stack([(x + 0.5) / X, (y + 0.5) / Y, (z + 0.5) / Z], axis=1)
        return u, valid

    def tile_of(self, slot):
        """(z, y, x) tile of slot(s) ``slot`` in the atlas."""
        tz, ty, tx = self.tiles
        return (slot // (tx * ty), (slot // tx) % ty, slot % tx)

    def lattice_index(self) -> np.ndarray:
        """Flat atlas texel → flat index (x fastest) of its lattice point on the dense fine lattice."""
        return self._texel_maps()[0]

    def owner(self) -> np.ndarray:
        """Flat atlas texel → flat texel it copies (itself for an owned texel), −1 for fixed texels."""
        return self._texel_maps()[1]

    def owned(self) -> np.ndarray:
        """Flat atlas texels that own their value (the band's parameters)."""
        own = self.owner()
        return own == np.arange(own.size)

    # --- numpy conversions --------------------------------------------------
    @classmethod
    def from_dense(cls, keep: np.ndarray, grids: dict, brick: int = BRICK) -> "Band":
        """A band over the bricks ``keep`` holding the values of dense fine lattices ``grids``.

        ``grids`` maps names to ``(Zf, Yf, Xf)`` or ``(Zf, Yf, Xf, C)`` arrays on one lattice.
        """
        shapes = {tuple(np.asarray(v).shape[:3]) for v in grids.values()}
        if len(shapes) != 1:
            raise ValueError(f"grids: expected one lattice shape, got {sorted(shapes)}")
        shape = shapes.pop()
        keep = np.asarray(keep, bool)
        if keep.shape != brick_grid_shape(shape, brick):
            raise ValueError(f"keep: expected shape {brick_grid_shape(shape, brick)}, got {keep.shape}")
        index = np.full(keep.shape, -1, np.int32)
        index[keep] = np.arange(int(keep.sum()), dtype=np.int32)
        band = cls(index, shape, {}, brick)
        for k, v in grids.items():
            band.set_dense(k, v)
        return band

    def set_dense(self, name: str, dense: np.ndarray) -> None:
        """Fill grid ``name``'s atlas from a dense fine lattice (every texel, copies included)."""
        if name not in BAND_GRIDS:
            raise ValueError(f"band grid: unknown name {name!r} (expected one of {', '.join(BAND_GRIDS)})")
        C = BAND_GRIDS[name]
        d = np.asarray(dense, np.float32)
        if d.ndim == 3:
            d = d[..., None]
        if d.shape != self.shape + (C,):
            raise ValueError(f"{name}: expected a dense lattice of shape {self.shape + (C,)}, got {d.shape}")
        lattice, _, valid = self._texel_maps()
        flat = d.reshape(-1, C)
        atlas = np.where(valid[:, None], flat[lattice], 0.0).astype(np.float32)
        self.grids[name] = atlas.reshape(self.atlas_shape(C))

    def to_dense(self, name: str, base: np.ndarray, add: bool = False) -> np.ndarray:
        """Dense fine lattice of grid ``name``: ``base`` (Zf, Yf, Xf[, C]) with the band's owned texels
        written over it, or (``add``, for σ's residual) added to it."""
        a = self.grids[name]
        C = a.shape[-1]
        out = np.array(base, np.float32, copy=True)
        squeeze = out.ndim == 3
        if squeeze:
            out = out[..., None]
        if out.shape != self.shape + (C,):
            raise ValueError(f"base: expected shape {self.shape + (C,)}, got {out.shape}")
        lattice, _, _ = self._texel_maps()
        own = self.owned()
        if add:
            out.reshape(-1, C)[lattice[own]] += a.reshape(-1, C)[own]
        else:
            out.reshape(-1, C)[lattice[own]] = a.reshape(-1, C)[own]
        return out[..., 0] if squeeze else out

    def brick_mask(self) -> np.ndarray:
        """(Zb, Yb, Xb) bool: the bricks in the band."""
        return self.index >= 0

    def cell_mask(self, coarse_shape) -> np.ndarray:
        """The cells of a dense (Z, Y, X) grid of the same box that a band brick overlaps."""
        out = np.zeros(tuple(coarse_shape), bool)
        for b in np.argwhere(self.index >= 0):
            lo = [int(np.floor((bi * self.brick + 0.5) * n / f)) for bi, n, f in zip(b, coarse_shape, self.shape)]
            hi = [int(np.ceil(((bi + 1) * self.brick + 0.5) * n / f)) for bi, n, f in zip(b, coarse_shape, self.shape)]
            out[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
        return out

    def tv_pairs(self) -> dict:
        """Forward-difference pairs of owned texels inside tiles, in :func:`~npr_mi.fit.losses.tv_pairs`' form.

        ``shape`` is the atlas's (Z, Y, X); each axis is normalised by the pair count of the
        dense fine lattice (so a weight means what it means on a dense grid of that lattice).
        """
        e = self.brick + 1
        A = self.atlas_shape(1)[:3]
        own = self.owned().reshape(A)
        strides = (A[1] * A[2], A[2], 1)
        out = {"shape": A, "axes": []}
        coord = np.indices(A)
        for ax in range(3):
            first = own & ((coord[ax] % e) < self.brick)
            idx = np.flatnonzero(first).astype(np.uint32)
            n = list(self.shape)
            n[ax] -= 1
            out["axes"].append((upload(idx, mi.UInt32, np.uint32), strides[ax], int(np.prod(n))))
        return out

    # --- Dr.Jit --------------------------------------------------------------
    def locate(self, u: mi.Point3f, index: mi.Int32):
        """Slot of the brick holding texture points ``u`` and their coordinates in the atlas.

        Parameters
        ----------
        u : mi.Point3f
            Texture coordinates in [0, 1]³ of the box.
        index : mi.Int32
            :attr:`index` flattened (x fastest), as uploaded by the field.

        Returns
        -------
        in_band : mi.Bool
        ua : mi.Point3f
            Atlas texture coordinates (meaningful where ``in_band``).
        """
        Z, Y, X = self.shape
        B, e = self.brick, self.brick + 1
        nbz, nby, nbx = self.index.shape
        tz, ty, tx = self.tiles
        dims = (X, Y, Z)
        pos = [dr.clip(c * float(n) - 0.5, 0.0, float(n - 1)) for c, n in zip((u.x, u.y, u.z), dims)]
        cell = [dr.clip(mi.Int32(dr.floor(p)), 0, n - 2) for p, n in zip(pos, dims)]
        brick = [c // B for c in cell]
        brick = [dr.minimum(b, nb - 1) for b, nb in zip(brick, (nbx, nby, nbz))]
        flat = (brick[2] * nby + brick[1]) * nbx + brick[0]
        slot = dr.gather(mi.Int32, index, mi.UInt32(flat))
        in_band = slot >= 0
        s = dr.maximum(slot, 0)
        tile = (s % tx, (s // tx) % ty, s // (tx * ty))
        loc = [dr.clip(p - mi.Float(b * B), 0.0, float(B)) for p, b in zip(pos, brick)]
        ua = mi.Point3f(*((mi.Float(t * e) + l + 0.5) / float(n * e)
                          for t, l, n in zip(tile, loc, (tx, ty, tz))))
        return in_band, ua


def consolidate(grad, owner: mi.Int32, fixed: mi.Bool):
    """Gradients of an atlas with each copy's gradient summed onto its owner and shared back.

    ``owner`` (:meth:`Band.owner` uploaded; −1 entries are fixed texels, whose gradient
    becomes 0) and ``fixed`` (``owner < 0``) are per texel; ``grad`` is flat per texel and
    channel (channels fastest), as ``mi.Float``.
    """
    n = dr.width(owner)
    C = dr.width(grad) // max(n, 1)
    out = dr.zeros(mi.Float, dr.width(grad))
    tgt = dr.maximum(owner, 0)
    for c in range(C):
        src = mi.UInt32(dr.arange(mi.UInt32, n) * C + c)
        dst = mi.UInt32(tgt) * C + c
        g = dr.gather(mi.Float, grad, src)
        dr.scatter_reduce(dr.ReduceOp.Add, out, dr.select(fixed, 0.0, g), dst)
    res = dr.zeros(mi.Float, dr.width(grad))
    for c in range(C):
        src = mi.UInt32(dr.arange(mi.UInt32, n) * C + c)
        dst = mi.UInt32(tgt) * C + c
        v = dr.gather(mi.Float, out, dst)
        dr.scatter(res, dr.select(fixed, 0.0, v), src)
    return res
