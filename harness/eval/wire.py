"""The policy server's wire format: msgpack, with numpy arrays as maps, openpi's way.

Arrays travel as {b"__ndarray__": True, b"data": bytes, b"dtype": str, b"shape": [..]} and numpy
scalars as {b"__npgeneric__": True, b"data": value, b"dtype": str}: the byte-keyed maps of
openpi's `msgpack_numpy`, so openpi's own clients receive numpy arrays from `thaw serve` and
send arrays it decodes. The string-keyed maps earlier harness clients sent are decoded too.

Only numpy and msgpack are needed, so a benchmark client in another Python environment
(LIBERO's robosuite 1.4 one, a robot's) can speak it. Arrays round-trip bit-exactly.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

PROTOCOL = "thaw-policy-ws/1"
_ND, _GENERIC = "__ndarray__", "__npgeneric__"


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "OVc":
            raise TypeError(f"arrays of dtype {obj.dtype} cannot be sent")
        return {b"__ndarray__": True, b"data": np.ascontiguousarray(obj).tobytes(), b"dtype": obj.dtype.str,
                b"shape": list(obj.shape)}
    if isinstance(obj, np.generic):
        if obj.dtype.kind in "OVc":
            raise TypeError(f"scalars of dtype {obj.dtype} cannot be sent")
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot send a {type(obj).__name__}")


def _field(obj: dict, name: str) -> Any:
    return obj[name.encode()] if name.encode() in obj else obj[name]


def _decode(obj: dict) -> Any:
    if obj.get(b"__ndarray__") or obj.get(_ND):
        dtype = np.dtype(_field(obj, "dtype"))
        return np.frombuffer(_field(obj, "data"), dtype=dtype).reshape(_field(obj, "shape")).copy()
    if obj.get(b"__npgeneric__") or obj.get(_GENERIC):
        return np.dtype(_field(obj, "dtype")).type(_field(obj, "data"))
    return obj


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, default=_encode, use_bin_type=True)


# What a server accepts from a client, checked by msgpack while it decodes: an observation is a few
# arrays (as bytes) and short strings; a 60 MiB list of ints would otherwise become 2 GB of Python
# objects before any check could look at it.
LIMITS = {"max_array_len": 1 << 16, "max_map_len": 1 << 10, "max_str_len": 1 << 20, "max_bin_len": 64 << 20}


def unpack(data: bytes, limits: bool = False) -> Any:
    """Decode a message; with `limits`, nested sizes over LIMITS raise ValueError while decoding."""
    # strict_map_key=False: openpi's maps have byte keys, which msgpack refuses as keys by default
    return msgpack.unpackb(data, object_hook=_decode, raw=False, strict_map_key=False, **(LIMITS if limits else {}))
