"""`thaw serve --protocol vla-eval`: the model-server side of vla-eval's benchmark protocol.

vla-eval (allenai/vla-evaluation-harness, PyPI `vla-eval`) runs benchmarks (LIBERO and its
variants, SimplerEnv, CALVIN, RoboTwin, ...) as websocket clients of a model server. Every message
is a msgpack map {"type", "payload", "seq", "timestamp"}:

  client -> server  hello          {harness_version, protocol_version, benchmark?}
  server -> client  hello          {harness_version, protocol_version, model_server, capabilities,
                                    observation_params}: the params are merged into the benchmark's
                                    own (LIBERO: send_wrist_image / send_state when the policy reads them)
  client -> server  episode_start  {task: {...}}           new episode: the action buffer is emptied
  client -> server  observation    {images: {view: HxWx3}, task_description, states, ...}
  server -> client  action         {actions: float32[A]}   ONE action per observation, same seq
  client -> server  episode_end    {metrics, steps, ...}
  server -> client  error          {error: text}           the client records the episode as failed

Arrays travel as string-keyed {"__ndarray__", "data", "dtype", "shape"} maps, and images (by
default) as {"__image__", "format": png | jpeg | raw, "data", "shape"}. The policy predicts a chunk;
the first `replan_steps` actions (default: the whole chunk) are answered one per observation
before the next inference, as vla-eval's own chunking model servers do. Images of another size are
resized with padding (openpi_compat); inference goes through the PolicyServer's batching loop, so
vla-eval's parallel shards are answered together.
"""

from __future__ import annotations

import asyncio
import collections
import io
import logging
import time
from typing import Any

import msgpack
import numpy as np

from harness.eval import openpi_compat
from harness.eval.server import PolicyServer

log = logging.getLogger("thaw.serve")
PROTOCOL_VERSION = 1  # vla-eval's protocol version this adapter speaks
TYPES = ("hello", "observation", "action", "episode_start", "episode_end", "error")
# what vla-eval's benchmarks send: the instruction and the proprioceptive state, by their key names
INSTRUCTION_KEYS = ("task_description", "instruction", "prompt", "language")
STATE_KEYS = ("states", "state")


def _decode(obj: dict) -> Any:
    if obj.get("__image__"):
        if obj["format"] == "raw":
            return np.frombuffer(obj["data"], dtype=np.dtype(obj["dtype"])).reshape(obj["shape"]).copy()
        from PIL import Image

        return np.asarray(Image.open(io.BytesIO(obj["data"])).convert("RGB"))
    if obj.get("__ndarray__"):
        dtype = np.dtype(obj["dtype"])
        if dtype.kind not in "biuf":
            raise ValueError(f"arrays of dtype {dtype} are not accepted")
        return np.frombuffer(obj["data"], dtype=dtype).reshape(obj["shape"]).copy()
    return obj


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return {"__ndarray__": True, "data": np.ascontiguousarray(obj).tobytes(), "dtype": obj.dtype.str,
                "shape": list(obj.shape)}
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot send a {type(obj).__name__}")


def unpack_message(data: bytes) -> dict[str, Any]:
    raw = msgpack.unpackb(data, object_hook=_decode, raw=False, max_bin_len=64 * 2**20)
    if not isinstance(raw, dict) or raw.get("type") not in TYPES or not isinstance(raw.get("payload"), dict):
        raise ValueError(f"a vla-eval message is a map with type ({' | '.join(TYPES)}) and a payload map")
    return raw


def pack_message(kind: str, payload: dict[str, Any], seq: int) -> bytes:
    return msgpack.packb({"type": kind, "payload": payload, "seq": int(seq), "timestamp": time.time()},
                         default=_encode, use_bin_type=True)


class VlaEvalServer(PolicyServer):
    """A PolicyServer whose connections speak vla-eval's protocol (one action per observation)."""

    def __init__(self, runner, *args, replan_steps: int | None = None, **kwargs):
        super().__init__(runner, *args, **kwargs)
        chunk = int(self.metadata["chunk"])
        self.replan_steps = chunk if replan_steps is None else int(replan_steps)
        if not 1 <= self.replan_steps <= chunk:
            from harness.errors import ThawError

            raise ThawError(f"--replan-steps must be between 1 and the served chunk ({chunk}), got {replan_steps}")
        self.metadata.update(protocol_adapter="vla-eval", replan_steps=self.replan_steps)

    def hello(self) -> dict[str, Any]:
        views = list(self.runner.views)
        params = {"send_state": True, "send_wrist_image": "wrist" in views}
        return {"harness_version": "thaw-harness", "protocol_version": PROTOCOL_VERSION, "model_server": "thaw",
                "capabilities": {}, "observation_params": params,
                "thaw": {k: v for k, v in self.metadata.items() if k != "type"}}

    def observation(self, payload: dict[str, Any]) -> dict[str, Any]:
        """vla-eval's observation as the harness's bare one (views by name; a lone image is the first view)."""
        images = payload.get("images")
        if not isinstance(images, dict) or not images:
            raise ValueError("observation needs images: {view: HxWx3 uint8}")
        views = list(self.runner.views)
        if not set(views) <= set(images) and len(images) == 1 and len(views) == 1:
            images = {views[0]: next(iter(images.values()))}
        text = next((payload[k] for k in INSTRUCTION_KEYS if k in payload), None)
        state = next((payload[k] for k in STATE_KEYS if k in payload), None)
        if text is None or state is None:
            raise ValueError(f"observation needs an instruction ({' | '.join(INSTRUCTION_KEYS)}) and a state "
                             f"({' | '.join(STATE_KEYS)}); for LIBERO set send_state (the hello asks for it)")
        picked = {v: images[v] for v in views if v in images}
        fitted = openpi_compat.fit_images(picked, self.runner.image_size, self.resize_images)
        return {"type": "infer", "obs": {"images": fitted, "state": np.asarray(state, np.float32),
                                         "instruction": str(text)}}

    async def _handle(self, ws) -> None:
        from websockets.exceptions import ConnectionClosed

        plan: collections.deque = collections.deque()
        try:
            async for data in ws:
                seq = 0
                try:
                    msg = unpack_message(data if isinstance(data, bytes) else data.encode())
                    seq, kind, payload = int(msg.get("seq", 0)), msg["type"], msg["payload"]
                    if kind == "hello":
                        await ws.send(pack_message("hello", self.hello(), seq))
                    elif kind in ("episode_start", "episode_end"):
                        plan.clear()  # a new episode never executes the last one's actions
                    elif kind == "observation":
                        if not plan:
                            plan.extend(await self._chunk(payload))
                        await ws.send(pack_message("action", {"actions": plan.popleft()}, seq))
                    elif kind == "error":
                        log.info("vla-eval client reported: %s", payload)
                except (ValueError, TypeError, msgpack.UnpackException) as exc:
                    await ws.send(pack_message("error", {"error": f"observation_failed: {exc}"}, seq))
                except Exception as exc:  # a bug: logged, the client told, the link kept (as vla-eval's servers)
                    log.exception("vla-eval request failed")
                    await ws.send(pack_message("error", {"error": f"internal: {type(exc).__name__}: {exc}"}, seq))
        except ConnectionClosed:
            log.info("client %s left without a close frame", getattr(ws, "remote_address", "?"))

    async def _chunk(self, payload: dict[str, Any]) -> list[np.ndarray]:
        request = self._request(self.observation(payload))
        future = asyncio.get_running_loop().create_future()
        self._queue.put_nowait((request, future))
        actions, _, _ = await future
        self.requests += 1
        return list(np.asarray(actions, np.float32)[: self.replan_steps])
