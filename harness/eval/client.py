"""A small synchronous client of `thaw serve` (numpy + msgpack + websockets only).

    with PolicyClient("ws://127.0.0.1:8000") as policy:
        policy.metadata["chunk"]                       # from the handshake
        out = policy.infer({"images": {...}, "state": s, "instruction": "pick up the red cube"})
        out["actions"]                                 # float32 [K, A], raw units
"""

from __future__ import annotations

import time
from typing import Any

from harness.eval.wire import PROTOCOL, pack, unpack


class PolicyServerError(RuntimeError):
    """The server answered with an error message."""


class PolicyClient:
    def __init__(self, url: str = "ws://127.0.0.1:8000", timeout: float = 60.0):
        from websockets.sync.client import connect

        self._connection = connect(url, max_size=64 * 2**20, compression=None, open_timeout=timeout)
        self.ws = self._connection.__enter__()  # the sync API wants a context manager
        self.timeout = timeout
        self.metadata: dict[str, Any] = unpack(self.ws.recv(timeout=timeout))
        if self.metadata.get("protocol") != PROTOCOL:
            raise PolicyServerError(f"server speaks {self.metadata.get('protocol')!r}, this client {PROTOCOL!r}")

    def _call(self, msg: dict) -> dict:
        self.ws.send(pack(msg))
        reply = unpack(self.ws.recv(timeout=self.timeout))
        if reply.get("type") == "error":
            raise PolicyServerError(reply["message"])
        return reply

    def infer(self, obs: dict, noise_seed: int | None = None) -> dict:
        """-> {"actions": [K, A], "noise_seed", "timing": {"infer_ms", "server_ms", "round_trip_ms"}}."""
        t0 = time.perf_counter()
        msg = {"type": "infer", "obs": obs}
        if noise_seed is not None:
            msg["noise_seed"] = int(noise_seed)
        reply = self._call(msg)
        reply["timing"]["round_trip_ms"] = (time.perf_counter() - t0) * 1e3
        return reply

    def health(self) -> dict:
        return self._call({"type": "health"})

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
