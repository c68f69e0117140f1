"""The policy server's wire format: msgpack, with numpy arrays as {dtype, shape, bytes} maps.

Only numpy and msgpack are needed, so a benchmark client in another Python environment
(LIBERO's robosuite 1.4 one, a robot's) can speak it. Arrays round-trip bit-exactly.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

ND = "__ndarray__"
PROTOCOL = "thaw-policy-ws/1"


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise TypeError("object arrays cannot be sent")
        return {ND: True, "dtype": obj.dtype.str, "shape": list(obj.shape), "data": np.ascontiguousarray(obj).tobytes()}
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot send a {type(obj).__name__}")


def _decode(obj: dict) -> Any:
    if obj.get(ND):
        return np.frombuffer(obj["data"], dtype=np.dtype(obj["dtype"])).reshape(obj["shape"]).copy()
    return obj


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_encode, use_bin_type=True)


def unpack(data: bytes) -> Any:
    return msgpack.unpackb(data, object_hook=_decode, raw=False)
