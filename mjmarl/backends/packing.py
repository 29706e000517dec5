"""Pack a pytree of per-env arrays into few arrays, and back.

Returning many small arrays from a jitted function costs a few microseconds
per array on the CPU, and so does each conversion of a returned array to
NumPy; at B = 1 that dominated a step.  The CPU engine packs its per-step
outputs into ``(B, P)`` blobs inside ``jit`` and unpacks them on the host as
NumPy views (no copies).  Every leaf of a 4-byte dtype (float32, int32,
uint32) or bool shares one uint32 *word blob*: a 4-byte leaf is bit-cast into
it, a bool leaf stored as 0 / 1, and each dtype's leaves sit side by side, so
the host takes one view per dtype of it.  The next step takes those blobs back
as they are (:meth:`Packer.unpack_one` slices its own inputs out of them
inside ``jit``): handing ``jit`` one JAX array instead of a dozen NumPy arrays
saves the per-argument conversion.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

_WORD = np.dtype(np.uint32)
#: the byte of a uint32 word that holds a bool's 0 / 1
_LOW_BYTE = 0 if sys.byteorder == "little" else 3


def _in_words(dt: np.dtype) -> bool:
    return dt.itemsize == 4 or dt == np.bool_


class Packer:
    """Layout of a pytree whose leaves are the arrays of one env.

    Leaves of a 4-byte dtype or bool share the word blob (blob 0); a leaf of
    another dtype shares a blob of its dtype; a leaf with at least
    ``own_blob`` elements per env is a blob of its own: at large B,
    concatenating big leaves costs more than it saves (XLA:CPU copies them
    element by element), while a blob of its own is the leaf itself, reshaped.

    ``dtypes`` and ``sizes`` are each blob's dtype and elements per env;
    ``slots`` is each leaf's (blob, offset, size, shape).
    """

    def __init__(self, example, own_blob: int | None = None):
        leaves, self.treedef = jax.tree.flatten(example)
        self._leaf_dtypes = [np.dtype(leaf.dtype) for leaf in leaves]
        self.dtypes: list[np.dtype] = []  # of each blob
        members: list[list[int]] = []  # leaf indices of each blob, in blob order
        shared: dict[object, int] = {}  # blob of each dtype's shared leaves ("w": words)
        for i, (leaf, dt) in enumerate(zip(leaves, self._leaf_dtypes, strict=True)):
            size = int(np.prod(leaf.shape, dtype=np.int64))
            if own_blob is not None and size >= own_blob:
                g = None
                name = None
            else:
                name = "w" if _in_words(dt) else dt
                g = shared.get(name)
            if g is None:  # a new blob: this leaf's own, or its dtype's first shared one
                g = len(self.dtypes)
                self.dtypes.append(_WORD if name == "w" else dt)
                members.append([])
                if name is not None:
                    shared[name] = g
            members[g].append(i)
        # the word blob first, and in it each dtype's leaves side by side (one
        # host view per dtype)
        w = shared.get("w")
        order = ([] if w is None else [w]) + [g for g in range(len(members)) if g != w]
        self.dtypes = [self.dtypes[g] for g in order]
        members = [sorted(members[g], key=lambda i: str(self._leaf_dtypes[i])) for g in order]
        self.slots: list[tuple[int, int, int, tuple]] = [None] * len(leaves)
        self.sizes: list[int] = []
        for g, idx in enumerate(members):
            off = 0
            for i in idx:
                shape = tuple(leaves[i].shape)
                size = int(np.prod(shape, dtype=np.int64))
                self.slots[i] = (g, off, size, shape)
                off += size
            self.sizes.append(off)
        self._members = members
        # which blob is the word blob (an own blob of a uint32 leaf is not one)
        self._words = [w is not None and g == 0 for g in range(len(members))]
        self._host_plan()

    def _host_plan(self):
        """How :meth:`unpack` takes each leaf out of the (B, P) blobs: the
        segments (one view of a blob per dtype of its leaves), then per leaf its
        segment, an int index (scalar) or slice (vector), and a shape if it is a
        matrix (an int index or slice needs no reshape, which costs per leaf)."""
        self._segments: list[tuple[int, int, int, np.dtype]] = []  # blob, start, stop, dtype
        seg_of: dict[tuple[int, np.dtype], int] = {}
        self._host = [None] * len(self.slots)
        for g, idx in enumerate(self._members):
            for i in idx:
                dt = self._leaf_dtypes[i]
                _, off, size, shape = self.slots[i]
                key = (g, dt)
                if key not in seg_of:
                    seg_of[key] = len(self._segments)
                    self._segments.append([g, off, off, dt])
                s = seg_of[key]
                seg = self._segments[s]
                seg[2] = off + size
                local = off - seg[1]
                self._host[i] = (
                    s,
                    local if shape == () else slice(local, local + size),
                    shape if len(shape) > 1 else None,
                )
        self._segments = [tuple(s) for s in self._segments]

    # ----------------------------------------------------------------- in jit
    def pack(self, tree):
        """Inside jit, for one env: a tuple of 1-D blobs."""
        leaves = jax.tree.leaves(tree)
        blobs = []
        for g, idx in enumerate(self._members):
            # concatenate each dtype's leaves, then bit-cast the (few) segments
            # into words: converting leaf by leaf kept XLA from fusing the
            # concatenation
            segs: dict[np.dtype, list] = {}
            for i in idx:
                segs.setdefault(self._leaf_dtypes[i], []).append(jnp.reshape(leaves[i], (-1,)))
            parts = [p[0] if len(p) == 1 else jnp.concatenate(p) for p in segs.values()]
            if self._words[g]:
                parts = [
                    x.astype(jnp.uint32)
                    if x.dtype == jnp.bool_
                    else jax.lax.bitcast_convert_type(x, jnp.uint32)
                    for x in parts
                ]
            blobs.append(parts[0] if len(parts) == 1 else jnp.concatenate(parts))
        return tuple(blobs)

    def unpack_one(self, blobs):
        """Inside jit, for one env: the pytree of :meth:`pack`'s 1-D blobs."""
        leaves = []
        for (g, off, size, shape), dt in zip(self.slots, self._leaf_dtypes, strict=True):
            x = blobs[g][off : off + size]
            if self._words[g]:
                x = x != 0 if dt == np.bool_ else jax.lax.bitcast_convert_type(x, dt)
            leaves.append(jnp.reshape(x, shape))
        return jax.tree.unflatten(self.treedef, leaves)

    # --------------------------------------------------------------- on host
    def zeros(self, batch: int):
        """On the host: all-zero (B, P) NumPy blobs."""
        return tuple(
            np.zeros((batch, n), dt) for dt, n in zip(self.dtypes, self.sizes, strict=True)
        )

    def _views(self, blobs):
        """Each segment of ``blobs`` as a (B, n) view of its leaves' dtype."""
        views = []
        for g, start, stop, dt in self._segments:
            v = blobs[g][:, start:stop]
            if self._words[g] and dt != _WORD:
                v = v.view(np.uint8)[:, _LOW_BYTE::4].view(dt) if dt == np.bool_ else v.view(dt)
            views.append(v)
        return views

    def pack_host(self, tree):
        """On the host: the (B, P) NumPy blobs of a pytree with a leading batch axis
        (what the jitted :meth:`pack` of each env returns, stacked)."""
        leaves = jax.tree.leaves(tree)
        batch = np.shape(leaves[0])[0]
        blobs = self.zeros(batch)
        for leaf, (g, off, size, _), dt in zip(leaves, self.slots, self._leaf_dtypes, strict=True):
            x = np.reshape(np.asarray(leaf, dt), (batch, size))
            dst = blobs[g][:, off : off + size]
            if self._words[g] and dt != np.bool_:
                dst = dst.view(dt)
            dst[...] = x
        return blobs

    def unpack(self, blobs):
        """On the host: the pytree with a leading batch axis, as NumPy views."""
        views = self._views([np.asarray(b) for b in blobs])
        batch = views[0].shape[0]
        leaves = [
            views[s][:, idx] if shape is None else views[s][:, idx].reshape((batch,) + shape)
            for s, idx, shape in self._host
        ]
        return jax.tree.unflatten(self.treedef, leaves)
