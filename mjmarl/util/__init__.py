"""Helpers every layer may use: NumPy/JAX array helpers (:mod:`.arrays`), atomic
file writes (:mod:`.atomic`) and where the packaged data lives (:mod:`.paths`)."""
