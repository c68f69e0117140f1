"""The Qwen-VL vision towers' grid-derived inputs, computed once per grid instead of every forward.

From `image_grid_thw` alone, transformers' Qwen3-VL and Qwen3.5 vision towers derive three
things at each forward: the rotary position ids of every patch (a Python loop over the
images), the interpolation taps and weights of the learned position grid, and the packed
sequence's image boundaries. A policy's views never change size, so the grid, and everything
derived from it, is the same at every call of a given batch size; on a CPU the position-id
loop alone is several milliseconds at batch 16 (32 views), a per-image cost that batching
cannot amortise.

transformers accepts these as precomputed inputs (`image_position_ids`, `image_interp_indices`,
`image_interp_weights`, `image_cu_seqlens`: `accepts_precomputed_kwargs` strips the prefix and
the vision helpers pop them). `VisionInputs` computes them with transformers' own helpers,
called exactly as the tower's forward calls them, and memoises them per grid, so the values
are the very tensors the forward would have built (`tests/test_vision_inputs.py`).
"""

from __future__ import annotations

from collections import OrderedDict

import torch
from torch import nn

# the tower attributes its forward reads to derive them; a tower lacking any is left alone
_ATTRS = ("num_grid_per_side", "interpolation_mode", "interpolation_align_corners", "spatial_merge_size")


class VisionInputs:
    """grid [N, 3] (CPU) -> {"image_position_ids", ...} for the model's inputs; {} for a tower
    that derives its inputs some other way. The most recent `size` grids are kept."""

    def __init__(self, vision: nn.Module, size: int = 32):
        self.size = size
        self._cache: OrderedDict[tuple, dict[str, torch.Tensor]] = OrderedDict()
        try:
            from transformers import vision_utils
        except ImportError:  # a transformers without the precompute helpers
            vision_utils = None
        supported = vision_utils is not None and all(hasattr(vision, a) for a in _ATTRS)
        self._helpers = vision_utils if supported else None
        self._vision = vision

    def __call__(self, grid: torch.Tensor | None) -> dict[str, torch.Tensor]:
        if grid is None or self._helpers is None:
            return {}
        key = tuple(map(tuple, grid.tolist()))
        found = self._cache.get(key)
        if found is None:
            found = self._cache[key] = self._compute(grid)
            while len(self._cache) > self.size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return dict(found)

    def _compute(self, grid: torch.Tensor) -> dict[str, torch.Tensor]:
        h, v = self._helpers, self._vision
        indices, weights = h.get_vision_interpolation_indices_and_weights(
            grid, num_grid_per_side=v.num_grid_per_side, mode=v.interpolation_mode,
            align_corners=v.interpolation_align_corners, spatial_merge_size=v.config.spatial_merge_size)
        return {"image_position_ids": h.get_vision_position_ids(grid, v.spatial_merge_size),
                "image_interp_indices": indices, "image_interp_weights": weights,
                "image_cu_seqlens": h.get_vision_cu_seqlens(grid)}
