"""Interfaces over the batched core: PettingZoo (and later SB3)."""
