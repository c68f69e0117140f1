"""What `thaw serve` does so openpi's own clients work at their defaults, beside the wire format.

- Image size. openpi's policies take any camera size and resize it with zero padding to the
  model's size on the server (openpi_client.image_tools.resize_with_pad: aspect kept, bilinear,
  centred on black); openpi's LIBERO example resizes to 224 before sending. A bare observation's
  square-or-not uint8 images of another size are therefore resized the same way to the served
  size, unless the server runs with `--no-resize`, where the error names the size to send.
  Requests in the harness's own format ("type": "infer") are never resized: the harness's client
  sends the served size, and a wrong one is an error there.
- Replanning. openpi's example executes the first `replan_steps` actions of each chunk (default
  5) and asserts the chunk is at least that long: any replan interval from 1 to the served
  chunk works, stated in the metadata as `replan_steps_max`.
- Control messages. openpi's server (checked at its main branch as of 2026-06) has none: every
  message is an observation for `infer`, and its client's `reset()` sends nothing. Clients that
  mark episodes send {"type": "reset" | "episode_start" | "episode_end"}: the served policy holds
  no state between calls, so each is acknowledged ({"type": <same>, "ok": true}) and changes nothing.
"""

from __future__ import annotations

from typing import Any

import numpy as np

CONTROL_TYPES = ("reset", "episode_start", "episode_end")
RESIZE_METHOD = "resize_with_pad"  # openpi's name for it: aspect kept, bilinear, zero padding, centred


def resize_with_pad(image: np.ndarray, size: int) -> np.ndarray:
    """One HxWx3 uint8 image fitted into size x size: scaled by the larger side (aspect kept,
    bilinear) and centred on zeros, as openpi resizes its observations."""
    from PIL import Image

    h, w = image.shape[:2]
    if (h, w) == (size, size):
        return image
    ratio = max(w / size, h / size)
    new_w, new_h = int(w / ratio), int(h / ratio)
    resized = np.asarray(Image.fromarray(image).resize((new_w, new_h), resample=Image.BILINEAR))
    out = np.zeros((size, size, 3), np.uint8)
    top, left = max(0, (size - new_h) // 2), max(0, (size - new_w) // 2)
    out[top:top + new_h, left:left + new_w] = resized
    return out


def fit_images(images: dict[str, Any], size: int, resize: bool) -> dict[str, Any]:
    """A bare observation's images at the served size. What is not an HxWx3 uint8 image passes
    through unchanged, for the request's own checks to name."""
    out = {}
    for view, value in images.items():
        ok = isinstance(value, np.ndarray) and value.ndim == 3 and value.shape[2] == 3 and value.dtype == np.uint8
        if ok and value.shape[:2] != (size, size):
            if not resize:
                raise ValueError(f"view '{view}' is {value.shape[0]}x{value.shape[1]}, the policy takes {size}x{size} "
                                 f"(openpi's LIBERO example: --args.resize-size {size}; or serve without --no-resize)")
            value = resize_with_pad(value, size)
        out[view] = value
    return out


def metadata(chunk: int, resize: bool) -> dict[str, Any]:
    """What the handshake states for openpi's clients."""
    return {"replan_steps_max": int(chunk), "image_resize": RESIZE_METHOD if resize else None}


def control_reply(kind: str) -> dict[str, Any]:
    return {"type": kind, "ok": True}
