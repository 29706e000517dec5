"""Pack a pytree of per-env arrays into one array per dtype, and back.

Returning many small arrays from a jitted function costs a few microseconds
per array on the CPU; at B = 1 that dominated a step.  The CPU engine packs
its per-step outputs into one ``(B, P)`` blob per dtype inside ``jit`` and
unpacks them on the host as NumPy views (no copies).  The next step takes
those blobs back as they are (:meth:`Packer.unpack_one` slices its own inputs
out of them inside ``jit``): handing ``jit`` a few JAX arrays instead of a
dozen NumPy arrays saves the per-argument conversion.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


class Packer:
    """Layout of a pytree whose leaves are the arrays of one env.

    Leaves share one blob per dtype, except a leaf with at least ``own_blob``
    elements per env, which is a blob of its own: at large B, concatenating big
    leaves costs more than it saves (XLA:CPU copies them element by element; at
    64 drones and B = 1024 packing the observations took a quarter of the task
    logic's time), while a blob of its own is the leaf itself, reshaped.
    """

    def __init__(self, example, own_blob: int | None = None):
        leaves, self.treedef = jax.tree.flatten(example)
        self.dtypes: list[np.dtype] = []  # of each blob
        self.slots: list[tuple[int, int, int, tuple]] = []  # (blob, offset, size, shape)
        shared: dict[np.dtype, int] = {}  # blob index of each dtype's shared blob
        sizes: list[int] = []
        for leaf in leaves:
            dt = np.dtype(leaf.dtype)
            size = int(np.prod(leaf.shape, dtype=np.int64))
            own = own_blob is not None and size >= own_blob
            g = None if own else shared.get(dt)
            if g is None:  # a new blob: this leaf's own, or its dtype's first shared one
                g = len(self.dtypes)
                self.dtypes.append(dt)
                sizes.append(0)
                if not own:
                    shared[dt] = g
            self.slots.append((g, sizes[g], size, tuple(leaf.shape)))
            sizes[g] += size
        self.sizes = sizes
        # how unpack takes each leaf out of a (B, P) blob: an int index for a
        # scalar and a slice for a vector need no reshape (0.6 us a leaf)
        self._host = [
            (g, off if shape == () else slice(off, off + size), shape if len(shape) > 1 else None)
            for g, off, size, shape in self.slots
        ]

    def pack(self, tree):
        """Inside jit, for one env: a tuple of 1-D arrays, one per dtype."""
        leaves = jax.tree.leaves(tree)
        parts: list[list] = [[] for _ in self.dtypes]
        for leaf, (g, _, _, _) in zip(leaves, self.slots, strict=True):
            parts[g].append(jnp.reshape(leaf, (-1,)))
        return tuple(jnp.concatenate(p) for p in parts)

    def unpack_one(self, blobs):
        """Inside jit, for one env: the pytree of :meth:`pack`'s 1-D blobs."""
        leaves = [
            jnp.reshape(blobs[g][off : off + size], shape) for g, off, size, shape in self.slots
        ]
        return jax.tree.unflatten(self.treedef, leaves)

    def zeros(self, batch: int):
        """On the host: all-zero (B, P) NumPy blobs."""
        return tuple(
            np.zeros((batch, n), dt) for dt, n in zip(self.dtypes, self.sizes, strict=True)
        )

    def pack_host(self, tree):
        """On the host: the (B, P) NumPy blobs of a pytree with a leading batch axis
        (what the jitted :meth:`pack` of each env returns, stacked)."""
        leaves = jax.tree.leaves(tree)
        batch = np.shape(leaves[0])[0]
        blobs = self.zeros(batch)
        for leaf, (g, off, size, _) in zip(leaves, self.slots, strict=True):
            blobs[g][:, off : off + size] = np.reshape(leaf, (batch, size))
        return blobs

    def unpack(self, blobs):
        """On the host: the pytree with a leading batch axis, as NumPy views."""
        blobs = [np.asarray(b) for b in blobs]
        batch = blobs[0].shape[0]
        leaves = [
            blobs[g][:, idx] if shape is None else blobs[g][:, idx].reshape((batch,) + shape)
            for g, idx, shape in self._host
        ]
        return jax.tree.unflatten(self.treedef, leaves)
