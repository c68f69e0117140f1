"""Per-view image-token spans and mean pooling over them.

The backbone input holds, for each camera view in order, one contiguous run of image
placeholder tokens framed by start/end tokens. View c's span I_c is the c-th run of image
tokens in a row, wherever padding (left or right) puts the row's first token.
"""

from __future__ import annotations

import torch


def view_token_masks(input_ids: torch.Tensor, image_token_id: int, num_views: int) -> torch.Tensor:
    """Boolean [B, V, L]: True at the positions of view v's image placeholder tokens.

    Runs are told apart by their first token (an image token whose predecessor is not one),
    so the masks are disjoint by construction and cover only image positions.
    """
    is_img = input_ids == image_token_id  # [B, L]
    prev = torch.zeros_like(is_img)
    prev[:, 1:] = is_img[:, :-1]
    run_start = is_img & ~prev
    run_index = torch.cumsum(run_start.long(), dim=1) - 1  # index of the run each position is in
    runs = run_start.sum(dim=1)
    if (runs != num_views).any():
        bad = int((runs != num_views).nonzero()[0, 0])
        raise ValueError(
            f"row {bad} of the batch has {int(runs[bad])} image-token runs, expected one per view ({num_views})"
        )
    views = torch.arange(num_views, device=input_ids.device).view(1, num_views, 1)
    return is_img.unsqueeze(1) & (run_index.unsqueeze(1) == views)


def pool_views(hidden: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
    """Mean of `hidden` [B, L, D] over each view's positions -> [B, V, D] (computed in float32)."""
    weights = masks.to(torch.float32)
    counts = weights.sum(dim=-1, keepdim=True).clamp_min(1.0)
    return torch.einsum("bvl,bld->bvd", weights, hidden.float()) / counts
