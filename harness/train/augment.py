"""Random-shift augmentation of the training images: each view of each sample is padded by
`shift` pixels (edge pixels repeated) and cropped back to its size at a random offset.

Why: a small student trained from scratch on a few dozen demonstrations memorises where objects
sat in its training frames; shifting the image by a few pixels makes it read the object's position
relative to the gripper instead (the standard lever of image behaviour cloning from few demos).
The teacher's target is left as it is: the cached feature describes the scene, which a shift of a
few pixels does not change. Offsets come from one generator per stream position (as the flow draws
do), so a resumed run sees the same shifts as an uninterrupted one.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def shift_offsets(seed: int, positions: list[int], views: int, shift: int) -> torch.Tensor:
    """[n, views, 2] integer (dy, dx) offsets in 0..2*shift, one seeded generator per position."""
    out = []
    for p in positions:
        g = torch.Generator().manual_seed((seed + 7) * 40_503 + 1_000_003 * p)
        out.append(torch.randint(0, 2 * shift + 1, (views, 2), generator=g))
    return torch.stack(out)


def random_shift(images: torch.Tensor, offsets: torch.Tensor, shift: int) -> torch.Tensor:
    """images [n, views, H, W, C] (any dtype) shifted by offsets [n, views, 2]; same shape and dtype."""
    if shift <= 0:
        return images
    n, v, h, w, c = images.shape
    flat = images.reshape(n * v, h, w, c).permute(0, 3, 1, 2)
    padded = F.pad(flat.float(), (shift, shift, shift, shift), mode="replicate").to(images.dtype)
    crops = [padded[i, :, dy:dy + h, dx:dx + w] for i, (dy, dx) in enumerate(offsets.reshape(n * v, 2).tolist())]
    return torch.stack(crops).permute(0, 2, 3, 1).reshape(n, v, h, w, c).contiguous()
