"""Multimodal RoPE positions of the Qwen-VL families, for the rows `VLBackbone.encode` builds.

transformers computes them in `get_rope_index`, a Python loop over the rows of the batch and
the token groups of each row (a third of the backbone's time at batch 16 on a tiny model). Every
row here has the same prefix (per view: start token, image run, end token) and differs only by
its instruction's length and its padding, so the prefix's positions are built once and each
row's text continues from them. Same rule as transformers: a text token takes one position on
all three axes; an image run of h x w merged patches starting at position p takes (p, p + i,
p + j) for row i, column j, and the next token starts at p + max(h, w); padding takes 0.
"""

from __future__ import annotations

import torch


def prefix_positions(view_grids: list[tuple[int, int]]) -> tuple[torch.Tensor, int]:
    """Positions [3, P] of the views' framed image runs ((h, w) merged patches each) and the next position."""
    columns, cur = [], 0
    for h, w in view_grids:
        columns.append(torch.full((3, 1), cur))  # start token
        cur += 1
        hh, ww = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
        columns.append(torch.stack([torch.zeros(h * w, dtype=torch.long), hh.flatten(), ww.flatten()]) + cur)
        cur += max(h, w)
        columns.append(torch.full((3, 1), cur))  # end token
        cur += 1
    return torch.cat(columns, dim=1), cur


def mrope_position_ids(attention_mask: torch.Tensor, view_grids: list[tuple[int, int]]) -> torch.Tensor:
    """position_ids [3, B, L] for rows of the views' prefix then text, padded where attention_mask is 0."""
    prefix, nxt = prefix_positions(view_grids)
    B, L = attention_mask.shape
    text = (nxt + torch.arange(max(L - prefix.shape[1], 0))).expand(3, -1)
    table = torch.cat([prefix, text], dim=1)  # position of a row's r-th real token
    real = attention_mask.bool()
    rank = (real.long().cumsum(1) - 1).clamp_min(0)  # index of each real token within its row
    return table[:, rank] * real
