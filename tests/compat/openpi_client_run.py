"""Run inside a virtual environment holding openpi-client (not the harness): openpi's own
WebsocketClientPolicy and ActionChunkBroker against `thaw serve`, with the observation keys of
openpi's LIBERO example client. Prints one JSON line: metadata, the chunk, and the error text."""

import json
import sys

import numpy as np
from openpi_client import action_chunk_broker, websocket_client_policy

port, size, state_dim = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
rng = np.random.default_rng(0)
obs = {"observation/image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
       "observation/wrist_image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
       "observation/state": rng.normal(size=state_dim).astype(np.float32),
       "prompt": "put the bowl on the plate"}
client = websocket_client_policy.WebsocketClientPolicy(host="127.0.0.1", port=port)
meta = client.get_server_metadata()
broker = action_chunk_broker.ActionChunkBroker(client, action_horizon=int(meta["chunk"]))
steps = [broker.infer(obs) for _ in range(int(meta["chunk"]))]
chunk = np.stack([s["actions"] for s in steps])
assert all(isinstance(s["actions"], np.ndarray) for s in steps)
try:
    client.infer({"observation/image": obs["observation/image"], "prompt": "no state"})
    error = None
except RuntimeError as exc:
    error = str(exc)
images = {"agentview": obs["observation/image"].tolist(), "wrist": obs["observation/wrist_image"].tolist()}
print(json.dumps({"meta": {k: meta[k] for k in ("chunk", "action_dim", "views", "image_size")},
                  "chunk": chunk.tolist(), "dtype": str(chunk.dtype), "noise_seed": int(steps[0]["noise_seed"]),
                  "error": error, "obs": {"images": images, "state": obs["observation/state"].tolist(),
                                          "instruction": obs["prompt"]}}))
