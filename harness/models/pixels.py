"""A family's image processor as batched tensor operations over same-size views.

The transformers PIL processors walk a batch one image at a time (convert, resize, rescale,
normalise, patchify, each a NumPy call per image): at batch 16 with two views that loop cost
a fifth of `predict_action`. Every view in a batch has the same size, so the same arithmetic
runs here once over the whole [N, 3, H, W] stack. Rescaling and normalising act on each uint8
value alone, so the processor's own `rescale` and `normalize` are run once over the 256 values
of each channel and a batch is one table lookup per channel; then the same patch order. The
pixel values are bit-identical to the processor's; a view the processor would resize goes
through the processor's own PIL resize first, so resampling is unchanged too.
"""

from __future__ import annotations

import numpy as np
import torch


class BatchedPixels:
    """`pixels(images)` for uint8 images [N, H, W, 3] -> the processor's model inputs as tensors."""

    def __init__(self, processor, patch_grid: bool):
        self.processor = processor
        self.patch_grid = patch_grid  # Qwen-VL: flat patches + image_grid_thw; InternVL: [N, 3, H, W]
        self.table = _value_table(processor)  # float32 [3, 256]: channel, uint8 value -> pixel value

    def _target_size(self, height: int, width: int) -> tuple[int, int]:
        p = self.processor
        if not p.do_resize:
            return height, width
        if self.patch_grid:
            from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import smart_resize

            return smart_resize(height, width, factor=p.patch_size * p.merge_size,
                                min_pixels=p.size.shortest_edge, max_pixels=p.size.longest_edge)
        return p.size.height, p.size.width

    def _resize(self, chw: np.ndarray) -> np.ndarray:
        """One image through the processor's own resize (PIL resampling, exactly as it does it)."""
        p = self.processor
        if self.patch_grid:
            return p.resize(chw, size=p.size, resample=p.resample, factor=p.patch_size * p.merge_size)
        return p.resize(chw, size=p.size, resample=p.resample)

    def __call__(self, images: np.ndarray | torch.Tensor) -> dict[str, torch.Tensor]:
        x = torch.as_tensor(images)
        if x.dtype != torch.uint8 or x.dim() != 4 or x.shape[-1] != 3:
            raise ValueError(f"expected uint8 RGB images [N, H, W, 3], got {tuple(x.shape)} {x.dtype}")
        x = x.permute(0, 3, 1, 2)  # the processors work channels-first
        N, _, H, W = x.shape
        h, w = self._target_size(H, W)
        if (h, w) != (H, W):
            x = torch.from_numpy(np.stack([self._resize(np.ascontiguousarray(img)) for img in x.numpy()]))
            if x.dtype != torch.uint8:  # what PIL resampling of uint8 views gives back; the table needs it
                raise TypeError(f"the image processor's resize returned {x.dtype}, expected uint8")
        u8 = x.numpy()
        out = np.empty(u8.shape, np.float32)
        for c in range(u8.shape[1]):
            np.take(self.table[c], u8[:, c], out=out[:, c])
        x = torch.from_numpy(out)
        if not self.patch_grid:
            return {"pixel_values": x}
        return self._patchify(x, h, w)

    def _patchify(self, x: torch.Tensor, h: int, w: int) -> dict[str, torch.Tensor]:
        """The Qwen-VL patch layout: per image, merge blocks row-major, each patch C x T x p x p."""
        p = self.processor
        ps, m, t = p.patch_size, p.merge_size, p.temporal_patch_size
        N, C = x.shape[:2]
        gh, gw = h // ps, w // ps
        x = x.reshape(N, C, gh // m, m, ps, gw // m, m, ps).permute(0, 2, 5, 3, 6, 1, 4, 7)
        # a still image repeats itself over the temporal patch
        x = x.unsqueeze(6).expand(*x.shape[:6], t, ps, ps)
        pixel_values = x.reshape(N * gh * gw, C * t * ps * ps)
        grid = torch.tensor([[1, gh, gw]], dtype=torch.int64).expand(N, 3).contiguous()
        return {"pixel_values": pixel_values, "image_grid_thw": grid}


def _value_table(processor) -> np.ndarray:
    """The processor's rescale and normalise applied to every uint8 value of every channel."""
    values = np.broadcast_to(np.arange(256, dtype=np.uint8), (3, 1, 256)).copy()  # a 1 x 256 image, CHW
    image = values.astype(np.float32)
    if processor.do_rescale:
        image = processor.rescale(values, processor.rescale_factor)
    if processor.do_normalize:
        image = processor.normalize(image, processor.image_mean, processor.image_std)
    return np.ascontiguousarray(image[:, 0, :], dtype=np.float32)
