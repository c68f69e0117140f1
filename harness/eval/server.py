"""`thaw serve`: a policy behind a websocket, msgpack messages (the openpi/StarVLA convention).

A benchmark that cannot live in this Python environment (LIBERO needs robosuite 1.4; a real
robot has its own stack) connects, reads the handshake, and sends observations:

  server -> client on connect  {"type": "metadata", "protocol", "chunk", "action_dim", "state_dim",
                                 "views", "image_size", "checkpoint", "device", ...}
  client -> server             {"type": "infer", "obs": {"images": {view: uint8 HxWx3},
                                 "state": float32[S], "instruction": str}, "noise_seed": int?}
  server -> client             {"type": "actions", "actions": float32[K, A] (raw units),
                                 "noise_seed": int, "timing": {"infer_ms", "server_ms", "batch"}}
  client -> server             {"type": "health"}  ->  {"type": "health", "ok", "requests", "uptime_s",
                                 "batches", "largest_batch"}
  HTTP GET /healthz            200 "ok" (for load balancers and `curl`)

Bad messages get {"type": "error", "message"} and the connection stays open. What the model
could misread is refused or neutralised before a batch is built (a state that overflows once
normalised is refused; instruction text is tokenized as text, so "<|image_pad|>" typed in it is
never an image placeholder), and a request that still fails inside a batched forward fails alone:
the batch is run again one request at a time, so every other request gets the actions it would
have had without it. The actions come
from the same PolicyRunner as in-process evaluation, so equal requests give equal actions.
Without a noise_seed the server draws one from its own seeded counter (and returns it).

Concurrent clients (the shards of a sharded benchmark evaluation) are answered in batches: one
inference loop takes every request waiting when the model becomes free (up to `max_batch`,
waiting at most `max_wait_ms` for more to arrive) and runs one batched forward. A lone client
never waits and always gets batch-1 actions; a batched request's actions equal its batch-1 ones
up to float rounding (batched matmuls are not batch-invariant), as with in-process workers.

openpi's clients (`openpi_client.WebsocketClientPolicy`, `ActionChunkBroker`) work unchanged:
a message without a "type" is a bare observation and an inference request; its errors come back
as a text frame, which openpi's client raises as RuntimeError; arrays are openpi's byte-keyed
maps both ways (harness.eval.wire). A bare observation may use the harness's keys or those of
openpi's LIBERO example client, mapped by OPENPI_KEYS: `observation/image` is the policy's first
view, `observation/wrist_image` its "wrist" view, `observation/images/<view>` any view,
`observation/state` the state and `prompt` the instruction. Images must already be the served
size or are resized with padding to it, as openpi's policies do (harness.eval.openpi_compat; off
with `--no-resize`); `replan_steps_max` in the metadata is the longest replan interval the chunk allows.
A client that leaves without a close frame (openpi's never sends one) ends its connection normally.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from http import HTTPStatus
from typing import Any

import numpy as np

from harness.errors import ThawError
from harness.eval import openpi_compat
from harness.eval.episodes import stable_seed
from harness.eval.fingerprint import device_fingerprint
from harness.eval.wire import PROTOCOL, pack, unpack

log = logging.getLogger("thaw.serve")
# openpi's LIBERO example client's observation keys -> the harness request ("view:<name>" is an image;
# "view:0" the policy's first view)
OPENPI_KEYS = {"observation/image": "view:0", "observation/wrist_image": "view:wrist",
               "observation/state": "state", "prompt": "instruction"}
VIEW_PREFIX = "observation/images/"
MAX_INSTRUCTION_CHARS = 4096  # far above any benchmark's instruction; the tokenizer truncates anyway


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:37]}..."


def _converts_exactly(arr: np.ndarray, dtype) -> bool:
    """Whether `arr` becomes `dtype` without a value changing: integers within 0..255 for a uint8
    image, any real number for a float32 state."""
    if arr.dtype == dtype:
        return True
    if dtype == np.uint8:
        return arr.dtype.kind in "iu" and arr.min() >= 0 and arr.max() <= 255
    return arr.dtype.kind in "iuf"


def _array(value: Any, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
    """`value` as an array of `shape`, refusing a wrong shape or a dtype that would not convert
    exactly (a float image, a string state) instead of casting it."""
    arr = value if isinstance(value, np.ndarray) else np.asarray(value)
    if arr.shape != shape:
        raise ValueError(f"{name} has shape {arr.shape}, the policy takes {shape} {np.dtype(dtype).name}")
    if not _converts_exactly(arr, dtype):
        raise ValueError(f"{name} has dtype {arr.dtype}, the policy takes {np.dtype(dtype).name}")
    return arr.astype(dtype, copy=False)


class PolicyServer:
    def __init__(self, runner, host: str = "127.0.0.1", port: int = 8000, seed: int = 0, metadata: dict | None = None,
                 max_batch: int = 16, max_wait_ms: float = 0.0, resize_images: bool = True):
        if max_batch < 1 or not 0 <= max_wait_ms < 10_000:
            raise ThawError(f"the server's max_batch must be >= 1 and max_wait_ms in [0, 10000), got {max_batch} "
                            f"and {max_wait_ms}")
        self.runner, self.host, self.port, self.seed = runner, host, port, seed
        self.max_batch, self.max_wait_s = int(max_batch), float(max_wait_ms) / 1000
        # "device": where the actions are computed (the GPU, torch and its kernels), which a client in
        # another environment cannot see but its records need (analysis.replicates)
        self.metadata = {"type": "metadata", "protocol": PROTOCOL, **runner.metadata(),
                         "device": device_fingerprint(getattr(runner, "device", "cpu")), **(metadata or {})}
        self.resize_images = bool(resize_images)  # openpi observations of another size (openpi_compat)
        if "chunk" in self.metadata:
            self.metadata.update(openpi_compat.metadata(self.metadata["chunk"], self.resize_images))
        self.requests = 0
        self.drawn = 0  # noise seeds drawn for requests that brought none
        self.batch_sizes: dict[int, int] = {}
        self.started = time.time()
        self._queue: asyncio.Queue | None = None  # (request, future) pairs for the inference loop
        self._batcher: asyncio.Task | None = None
        self._server = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    # ---- message handling --------------------------------------------------------------------
    def bare_observation(self, obs: dict) -> dict:
        """A bare observation (openpi's convention) as the harness's {images, state, instruction}."""
        odd = next((k for k in obs if not isinstance(k, str)), None)
        if odd is not None:
            raise ValueError(f"observation keys must be strings, got {_short(odd)} ({type(odd).__name__})")
        if {"images", "state", "instruction"} <= set(obs):
            given = {k: obs[k] for k in ("images", "state", "instruction")}
            if isinstance(given["images"], dict):
                given["images"] = openpi_compat.fit_images(given["images"], self.runner.image_size, self.resize_images)
            return given
        views = list(self.runner.views)
        out: dict[str, Any] = {"images": {}}
        for key, value in obs.items():
            target = OPENPI_KEYS.get(key) or (f"view:{key[len(VIEW_PREFIX):]}" if key.startswith(VIEW_PREFIX) else None)
            if target is None:
                continue  # openpi clients send extra keys; what the policy does not read is ignored
            if target.startswith("view:"):
                view = views[0] if target == "view:0" else target[5:]
                out["images"][view] = value
            else:
                out[target] = value
        missing = [v for v in views if v not in out["images"]] + [k for k in ("state", "instruction") if k not in out]
        if missing:
            raise ValueError(f"observation lacks {', '.join(missing)}: send images/state/instruction, or openpi's "
                             f"keys {', '.join(OPENPI_KEYS)} (and observation/images/<view>); policy views: "
                             f"{', '.join(views)}")
        out["images"] = openpi_compat.fit_images(out["images"], self.runner.image_size, self.resize_images)
        return out

    def _request(self, msg: dict) -> dict:
        """Check an infer message and make it a PolicyRunner request; ValueError names what is wrong.

        Every check is cheap and comes before any computation, so a malformed message costs the
        server nothing and never reaches the model (which would drop the connection)."""
        obs = msg.get("obs")
        if not isinstance(obs, dict) or not {"images", "state", "instruction"} <= set(obs):
            raise ValueError("infer needs obs = {images: {view: HxWx3 uint8}, state, instruction}")
        seed = msg.get("noise_seed")
        if seed is None:
            seed = stable_seed("serve", self.seed, self.drawn)
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= int(seed) < 2**63:
            raise ValueError(f"noise_seed must be an integer in [0, 2^63), got {_short(seed)}")
        views, size = list(self.runner.views), self.runner.image_size
        raw = obs["images"]
        if not isinstance(raw, dict):
            raise ValueError(f"images must be a map view -> HxWx3 uint8 array (views: {', '.join(views)}), "
                             f"got a {type(raw).__name__}")
        odd = next((v for v in raw if not isinstance(v, str)), None)
        if odd is not None:
            raise ValueError(f"images keys must be view names (strings), got {_short(odd)}")
        unknown = [v for v in raw if v not in views]
        missing = [v for v in views if v not in raw]
        if unknown or missing:
            what = f"unknown view '{unknown[0]}'" if unknown else f"no '{missing[0]}' view"
            raise ValueError(f"images has {what}; the policy takes exactly {', '.join(views)}")
        images = {v: _array(raw[v], f"view '{v}'", (size, size, 3), np.uint8) for v in views}
        state = _array(obs["state"], "state", (self.runner.state_dim,), np.float32)
        if not np.isfinite(state).all():
            raise ValueError("state holds NaN or inf; send finite values")
        norm = getattr(self.runner, "state_norm", None)
        if norm is not None:
            with np.errstate(over="ignore", invalid="ignore"):
                normalized = norm.normalize(state)
            if not np.isfinite(normalized).all():  # finite, but not once normalised: it would reach the model as inf
                raise ValueError("state overflows once normalised with the policy's statistics; send values in the "
                                 "units the policy was trained on")
        text = obs["instruction"]
        if not isinstance(text, str) or len(text) > MAX_INSTRUCTION_CHARS:
            got = f"{len(text)} characters" if isinstance(text, str) else f"a {type(text).__name__}"
            raise ValueError(f"instruction must be a string of at most {MAX_INSTRUCTION_CHARS} characters, got {got}")
        if msg.get("noise_seed") is None:
            self.drawn += 1
        return {"images": images, "state": state, "instruction": text, "noise_seed": int(seed)}

    async def _infer_loop(self) -> None:
        """The one consumer of the model (it is not re-entrant): each round takes what is waiting, up to
        max_batch (and what arrives within max_wait_ms), and answers it with one forward, computed in a
        worker thread so the event loop keeps reading other clients' requests meanwhile."""
        loop = asyncio.get_running_loop()
        while True:
            batch = [await self._queue.get()]
            deadline = loop.time() + self.max_wait_s
            while len(batch) < self.max_batch:
                try:
                    batch.append(self._queue.get_nowait())
                    continue
                except asyncio.QueueEmpty:
                    pass
                left = deadline - loop.time()
                if left <= 0:
                    break
                try:
                    batch.append(await asyncio.wait_for(self._queue.get(), left))
                except TimeoutError:
                    break
            await self._run_batch(batch)

    async def _run_batch(self, batch: list) -> None:
        """One forward for the batch; if it fails, each request runs alone: the one that fails is
        answered with its own error and every other one with the actions it would have had if the
        failing request had never come (batch-1 actions, which batched ones equal up to rounding)."""
        t0 = time.perf_counter()
        try:
            actions = await asyncio.to_thread(self.runner.infer, [r for r, _ in batch])
        except Exception as exc:  # noqa: BLE001 - handed to the request's handler, which answers it
            if len(batch) == 1:
                if not batch[0][1].done():
                    batch[0][1].set_exception(exc)
                return
            log.warning("a batch of %d failed (%s: %s); its requests run one by one", len(batch),
                        type(exc).__name__, exc)
            for item in batch:
                await self._run_batch([item])
            return
        ms = (time.perf_counter() - t0) * 1e3
        self.batch_sizes[len(batch)] = self.batch_sizes.get(len(batch), 0) + 1
        for (_, fut), a in zip(batch, actions, strict=True):
            if not fut.done():  # its client may have left meanwhile
                fut.set_result((np.asarray(a, np.float32), ms, len(batch)))

    async def _answer(self, msg: Any) -> dict:
        if not isinstance(msg, dict):
            return {"type": "error", "message": "a message is a map: an observation, or one with a 'type' "
                                                "(infer | health | metadata)"}
        if "type" not in msg:  # openpi: the message is the observation
            try:
                msg = {"type": "infer", "obs": self.bare_observation(msg), "noise_seed": msg.get("noise_seed")}
            except ValueError as exc:
                return {"type": "error", "message": str(exc)}
        kind = msg["type"]
        if kind == "health":
            return {"type": "health", "ok": True, "requests": self.requests,
                    "uptime_s": round(time.time() - self.started, 3), "batches": sum(self.batch_sizes.values()),
                    "largest_batch": max(self.batch_sizes, default=0)}
        if kind == "metadata":
            return self.metadata
        if kind in openpi_compat.CONTROL_TYPES:  # episode markers: nothing to reset in a stateless policy
            return openpi_compat.control_reply(kind)
        if kind != "infer":
            return {"type": "error", "message": f"unknown message type '{kind}' (infer | health | metadata)"}
        t0 = time.perf_counter()
        try:
            request = self._request(msg)  # cheap checks: a malformed message never reaches the model
            future = asyncio.get_running_loop().create_future()
            self._queue.put_nowait((request, future))
            actions, infer_ms, size = await future
        except (ValueError, TypeError, ThawError) as exc:
            return {"type": "error", "message": str(exc)}
        self.requests += 1
        return {"type": "actions", "actions": actions, "noise_seed": request["noise_seed"],
                "timing": {"infer_ms": infer_ms, "server_ms": (time.perf_counter() - t0) * 1e3, "batch": size}}

    async def _handle(self, ws) -> None:
        from websockets.exceptions import ConnectionClosedError, ConnectionClosedOK

        try:
            await ws.send(pack(self.metadata))
            async for data in ws:
                try:
                    msg = unpack(data, limits=True) if isinstance(data, bytes) else None
                except Exception as exc:  # not msgpack, or a nested size over the limits
                    msg, why = None, str(exc) or type(exc).__name__
                else:
                    why = "not msgpack (send a msgpack map)"
                try:
                    reply = await self._answer(msg) if msg is not None else {"type": "error", "message": why}
                except Exception as exc:  # a bug: logged with its traceback, the client told, the link kept
                    log.exception("request failed")
                    reply = {"type": "error", "message": f"internal server error: {type(exc).__name__}: {exc}"}
                bare = isinstance(msg, dict) and "type" not in msg
                if bare and reply.get("type") == "error":
                    await ws.send(reply["message"])  # openpi's client raises a text frame as the server's error
                else:
                    await ws.send(pack(reply))
        except ConnectionClosedError:  # left without a close frame: how openpi's client always leaves
            log.info("client %s left without a close frame", getattr(ws, "remote_address", "?"))
        except ConnectionClosedOK:  # closed cleanly while its answer was computed: nothing to send it
            log.info("client %s closed before its answer was sent", getattr(ws, "remote_address", "?"))

    @staticmethod
    def _http(connection, request):
        if request.path == "/healthz":
            return connection.respond(HTTPStatus.OK, "ok\n")
        return None  # everything else is a websocket handshake

    # ---- lifecycle ---------------------------------------------------------------------------
    async def _start(self):
        from websockets.asyncio.server import serve

        try:
            self._server = await serve(self._handle, self.host, self.port, process_request=self._http,
                                       max_size=64 * 2**20, compression=None)
        except OSError as exc:  # port taken, no such host/address: the command line's fault, one line
            raise ThawError(f"cannot serve on {self.host}:{self.port}: {exc.strerror or exc}") from None
        self._queue = asyncio.Queue()
        self._batcher = asyncio.create_task(self._infer_loop())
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
            self._batcher.cancel()

        asyncio.run_coroutine_threadsafe(close(), self._loop).result(10)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(10)
        self._loop = None
