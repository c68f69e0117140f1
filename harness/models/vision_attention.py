"""Qwen-VL vision attention over a batch of equal-size images in one call.

Why this changes transformers' behaviour: the Qwen3-VL and Qwen3.5 vision towers pack every
image of a batch into one sequence and, outside flash attention, split it at the image
boundaries (`cu_seqlens`) and run attention image by image: a policy batch of 16 samples x 2
views is 32 attention calls per vision block, each on a handful of patches, and on a CPU their
per-call overhead is a large part of the vision tower. A policy's views all have the same size,
so every image holds the same number of patches and the packed sequence is a plain
[images, patches] batch: the same attention, one call.

`batch_equal_images(vlm)` gives each vision attention module of a loaded model a forward that
does exactly that when every image has the same length, and calls transformers' own forward
otherwise (images of different sizes, flash attention with its variable-length kernel,
attention dropout while training). Projections, rotary embedding and the attention function
are the module's own (`config._attn_implementation`): only the image-by-image loop is gone.
Each (image, head) is still attended on its own, so outputs equal the loop's
(`tests/test_vision_attention.py` compares them with the unmodified model).
"""

from __future__ import annotations

import sys

import torch
from torch import nn

from harness.models.patching import base_forward, loaded_classes, override_forward

MARKER = "_equal_images_batched"
# the vision attention classes whose forward loops over images (same code in both families)
_CLASSES = (("transformers.models.qwen3_vl.modeling_qwen3_vl", "Qwen3VLVisionAttention"),
            ("transformers.models.qwen3_5.modeling_qwen3_5", "Qwen3_5VisionAttention"))


def batch_equal_images(model: nn.Module) -> int:
    """Install the one-call forward on every looping vision attention module; -> how many. Idempotent."""
    return override_forward(model, loaded_classes(_CLASSES), _forward, MARKER)


def _equal_lengths(cu_seqlens: torch.Tensor) -> int | None:
    """The common image length of a packed sequence, or None if the images differ."""
    lengths = cu_seqlens[1:] - cu_seqlens[:-1]
    if len(lengths) == 0:
        return None
    first = int(lengths[0])
    return first if bool((lengths == first).all()) else None


def _forward(self, hidden_states: torch.Tensor, cu_seqlens: torch.Tensor,
             position_embeddings: tuple[torch.Tensor, torch.Tensor] | None = None,
             max_seqlen: int | None = None, **kwargs) -> torch.Tensor:
    own = sys.modules[type(self).__module__]  # the modeling module this class came from
    looped = base_forward(self, MARKER)  # transformers' forward, unbound
    if (own.is_flash_attention_requested(self.config) or (self.training and self.attention_dropout > 0)
            or kwargs.get("output_attentions")):
        return looped(self, hidden_states, cu_seqlens, position_embeddings, max_seqlen, **kwargs)
    length = _equal_lengths(cu_seqlens)
    if length is None:
        return looped(self, hidden_states, cu_seqlens, position_embeddings, max_seqlen, **kwargs)
    tokens = hidden_states.shape[0]
    images = tokens // length
    # [tokens, 3, heads, head_dim] -> q, k, v of [tokens, heads, head_dim], as transformers splits them
    q, k, v = self.qkv(hidden_states).reshape(tokens, 3, self.num_heads, -1).permute(1, 0, 2, 3).unbind(0)
    cos, sin = position_embeddings
    q, k = own.apply_rotary_pos_emb_vision(q, k, cos, sin)
    # the packed sequence is image-major: [images * length, heads, d] -> [images, heads, length, d]
    q, k, v = (t.reshape(images, length, self.num_heads, -1).transpose(1, 2) for t in (q, k, v))
    attend = own.ALL_ATTENTION_FUNCTIONS.get_interface(self.config._attn_implementation, own.eager_attention_forward)
    out, _ = attend(self, q, k, v, attention_mask=None, scaling=self.scaling, dropout=0.0, is_causal=False,
                    **kwargs)
    # the attention functions return [batch, length, heads, d]: image-major again
    return self.proj(out.reshape(tokens, -1).contiguous())
