"""Coupling masks that let every dimension be transformed (thesis §3.3.1).

A mask is a boolean vector of shape (D,): True marks a *conditioning* input
(passed through unchanged, fed to the conditioner), False marks an input that the
coupling layer transforms (distrax ``MaskedCoupling`` convention).

Layers come in complementary pairs: layer 2k uses a mask m_k, layer 2k+1 its
complement ~m_k, so each pair transforms every dimension exactly once. Pair 0
splits the coordinates in halves (first floor(D/2) conditioning); later pairs use
a random split drawn from ``seed`` (static, numpy), so that, without permutation
layers, every dimension is eventually conditioned on every other one. This works
for any D >= 2 (including odd D = 3, 7).
"""

from __future__ import annotations

import numpy as np


def coupling_masks(dim: int, num_layers: int, seed: int = 0) -> np.ndarray:
    """Alternating complementary masks, shape (num_layers, dim), dtype bool."""
    if dim < 2:
        raise ValueError(f"coupling masks need dim >= 2, got dim={dim}")
    if num_layers < 1:
        raise ValueError(f"num_layers must be >= 1, got num_layers={num_layers}")
    rng = np.random.default_rng(seed)
    half = dim // 2
    masks = np.zeros((num_layers, dim), dtype=bool)
    for layer in range(num_layers):
        pair, odd = divmod(layer, 2)
        if not odd:
            order = np.arange(dim) if pair == 0 else rng.permutation(dim)
            base = np.zeros(dim, dtype=bool)
            base[order[:half]] = True
        masks[layer] = ~base if odd else base
    return masks


def check_masks(masks: np.ndarray) -> None:
    """Raises ValueError unless the masks form a valid, complete coupling stack.

    Every layer must have at least one conditioning and one transformed input, and
    every dimension must be transformed (mask False) by at least one layer.
    """
    masks = np.asarray(masks)
    if masks.dtype != bool or masks.ndim != 2:
        raise ValueError(
            f"masks must be a bool array of shape (num_layers, dim), got dtype "
            f"{masks.dtype} and shape {masks.shape}")
    for layer, mask in enumerate(masks):
        if mask.all() or not mask.any():
            raise ValueError(
                f"mask of layer {layer} is {mask.astype(int).tolist()}: a coupling "
                "layer needs at least one conditioning and one transformed input")
    untouched = np.flatnonzero(masks.all(axis=0))
    if untouched.size:
        raise ValueError(
            f"the masks leave dimension(s) {untouched.tolist()} untouched by every "
            f"one of the {masks.shape[0]} coupling layer(s); use num_layers >= 2")
