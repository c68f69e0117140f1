"""`thaw serve`: a policy behind a websocket, msgpack messages (the openpi/StarVLA convention).

A benchmark that cannot live in this Python environment (LIBERO needs robosuite 1.4; a real
robot has its own stack) connects, reads the handshake, and sends observations:

  server -> client on connect  {"type": "metadata", "protocol", "chunk", "action_dim", "state_dim",
                                 "views", "image_size", "checkpoint", ...}
  client -> server             {"type": "infer", "obs": {"images": {view: uint8 HxWx3},
                                 "state": float32[S], "instruction": str}, "noise_seed": int?}
  server -> client             {"type": "actions", "actions": float32[K, A] (raw units),
                                 "noise_seed": int, "timing": {"infer_ms", "server_ms"}}
  client -> server             {"type": "health"}  ->  {"type": "health", "ok", "requests", "uptime_s"}
  HTTP GET /healthz            200 "ok" (for load balancers and `curl`)

Bad messages get {"type": "error", "message"} and the connection stays open. The actions come
from the same PolicyRunner as in-process evaluation, so equal requests give equal actions.
Without a noise_seed the server draws one from its own seeded counter (and returns it).
"""

from __future__ import annotations

import asyncio
import threading
import time
from http import HTTPStatus
from typing import Any

import numpy as np

from harness.eval.episodes import stable_seed
from harness.eval.wire import PROTOCOL, pack, unpack


class PolicyServer:
    def __init__(self, runner, host: str = "127.0.0.1", port: int = 8000, seed: int = 0, metadata: dict | None = None):
        self.runner, self.host, self.port, self.seed = runner, host, port, seed
        self.metadata = {"type": "metadata", "protocol": PROTOCOL, **runner.metadata(), **(metadata or {})}
        self.requests = 0
        self.started = time.time()
        self._lock = asyncio.Lock()  # one forward at a time: the model is not re-entrant
        self._server = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    # ---- message handling --------------------------------------------------------------------
    def _request(self, msg: dict) -> dict:
        obs = msg.get("obs")
        if not isinstance(obs, dict) or not {"images", "state", "instruction"} <= set(obs):
            raise ValueError("infer needs obs = {images: {view: HxWx3 uint8}, state, instruction}")
        seed = msg.get("noise_seed")
        if seed is None:
            seed = stable_seed("serve", self.seed, self.requests)
        images = {v: np.asarray(img, dtype=np.uint8) for v, img in obs["images"].items()}
        size = self.runner.image_size
        for v, img in images.items():
            if img.shape != (size, size, 3):
                raise ValueError(f"view '{v}' is {img.shape}, the policy takes ({size}, {size}, 3) uint8")
        state = np.asarray(obs["state"], dtype=np.float32)
        if state.shape != (self.runner.state_dim,):
            raise ValueError(f"state has shape {state.shape}, the policy takes ({self.runner.state_dim},)")
        return {"images": images, "state": state, "instruction": str(obs["instruction"]), "noise_seed": int(seed)}

    async def _answer(self, msg: Any) -> dict:
        if not isinstance(msg, dict) or "type" not in msg:
            return {"type": "error", "message": "a message is a map with a 'type' (infer | health | metadata)"}
        kind = msg["type"]
        if kind == "health":
            return {"type": "health", "ok": True, "requests": self.requests,
                    "uptime_s": round(time.time() - self.started, 3)}
        if kind == "metadata":
            return self.metadata
        if kind != "infer":
            return {"type": "error", "message": f"unknown message type '{kind}' (infer | health | metadata)"}
        t0 = time.perf_counter()
        try:
            request = self._request(msg)
        except (ValueError, TypeError) as exc:
            return {"type": "error", "message": str(exc)}
        async with self._lock:
            t1 = time.perf_counter()
            actions = await asyncio.to_thread(self.runner.infer, [request])
            t2 = time.perf_counter()
        self.requests += 1
        return {"type": "actions", "actions": np.asarray(actions[0], np.float32), "noise_seed": request["noise_seed"],
                "timing": {"infer_ms": (t2 - t1) * 1e3, "server_ms": (time.perf_counter() - t0) * 1e3}}

    async def _handle(self, ws) -> None:
        await ws.send(pack(self.metadata))
        async for data in ws:
            try:
                msg = unpack(data) if isinstance(data, bytes) else None
            except Exception:
                msg = None
            reply = await self._answer(msg) if msg is not None else {"type": "error", "message": "not msgpack"}
            await ws.send(pack(reply))

    @staticmethod
    def _http(connection, request):
        if request.path == "/healthz":
            return connection.respond(HTTPStatus.OK, "ok\n")
        return None  # everything else is a websocket handshake

    # ---- lifecycle ---------------------------------------------------------------------------
    async def _start(self):
        from websockets.asyncio.server import serve

        self._server = await serve(self._handle, self.host, self.port, process_request=self._http,
                                   max_size=64 * 2**20, compression=None)
        self.port = self._server.sockets[0].getsockname()[1]  # port 0: the OS chose one
        return self._server

    def serve_forever(self) -> None:
        async def main():
            server = await self._start()
            await server.serve_forever()

        asyncio.run(main())

    def start_in_thread(self) -> int:
        """Serve from a background thread (tests, benchmarks); -> the bound port."""
        ready = threading.Event()

        def run():
            self._loop = asyncio.new_event_loop()
            self._loop.run_until_complete(self._start())
            ready.set()
            self._loop.run_forever()

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()
        if not ready.wait(30):
            raise RuntimeError("policy server did not start")
        return self.port

    def stop(self) -> None:
        if self._loop is None:
            return

        async def close():
            self._server.close()
            await self._server.wait_closed()

        asyncio.run_coroutine_threadsafe(close(), self._loop).result(10)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(10)
        self._loop = None
