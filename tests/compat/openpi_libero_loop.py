"""Run inside the openpi-client environment: the policy side of openpi's LIBERO example
(examples/libero/main.py) at its defaults, with a stand-in for the LIBERO simulator.

What the example does with the policy, restated here: render 256x256 cameras, flip both images
180 degrees, resize them with padding to `resize_size` (224) with openpi_client.image_tools, send
{observation/image, observation/wrist_image, observation/state (eef pos + axis-angle + gripper, 8
numbers), prompt} through WebsocketClientPolicy, assert the chunk holds at least `replan_steps` (5)
actions, execute the first 5, and end the episode on any exception (logged, not raised: the silent
0% this checks against). Waits `num_steps_wait` (10) steps first; libero_spatial's limit is 220.

    python openpi_libero_loop.py PORT EPISODES
Prints one JSON line: calls made, exceptions the loop caught (their text), steps per episode."""

import collections
import json
import math
import sys

import numpy as np
from openpi_client import image_tools, msgpack_numpy, websocket_client_policy

RESIZE_SIZE, REPLAN_STEPS, NUM_STEPS_WAIT, MAX_STEPS = 224, 5, 10, 220  # the example's defaults
RESOLUTION = 256
DUMMY_ACTION = [0.0] * 6 + [-1.0]


class StandInLibero:
    """The observation keys and shapes of LIBERO's OffScreenRenderEnv; never succeeds."""

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def _obs(self):
        q = self.rng.normal(size=4)
        return {"agentview_image": self.rng.integers(0, 256, (RESOLUTION, RESOLUTION, 3), dtype=np.uint8),
                "robot0_eye_in_hand_image": self.rng.integers(0, 256, (RESOLUTION, RESOLUTION, 3), dtype=np.uint8),
                "robot0_eef_pos": self.rng.normal(size=3), "robot0_eef_quat": q / np.linalg.norm(q),
                "robot0_gripper_qpos": self.rng.uniform(0, 0.04, size=2)}

    def reset(self):
        return self._obs()

    def step(self, action):
        assert len(action) == 7
        return self._obs(), 0.0, False, {}


def quat_to_axis_angle(q):
    """xyzw quaternion -> axis * angle (robosuite's convention, as the example converts the eef pose)."""
    w = float(np.clip(q[3], -1.0, 1.0))
    s = math.sqrt(max(0.0, 1.0 - w * w))
    if s < 1e-8:
        return np.zeros(3)
    return np.asarray(q[:3]) * 2.0 * math.acos(w) / s


def main(port, episodes):
    client = websocket_client_policy.WebsocketClientPolicy("127.0.0.1", port)
    packer = msgpack_numpy.Packer()
    calls, caught, steps, markers = 0, [], [], []
    for episode in range(episodes):
        # what clients that mark episodes send first (openpi's own sends nothing): answered, not an error
        client._ws.send(packer.pack({"type": "episode_start"}))
        markers.append(msgpack_numpy.unpackb(client._ws.recv()))
        env = StandInLibero(episode)
        obs = env.reset()
        plan = collections.deque()
        t = 0
        while t < MAX_STEPS + NUM_STEPS_WAIT:
            try:
                if t < NUM_STEPS_WAIT:
                    obs, _, done, _ = env.step(DUMMY_ACTION)
                    t += 1
                    continue
                img = np.ascontiguousarray(obs["agentview_image"][::-1, ::-1])
                wrist = np.ascontiguousarray(obs["robot0_eye_in_hand_image"][::-1, ::-1])
                img = image_tools.convert_to_uint8(image_tools.resize_with_pad(img, RESIZE_SIZE, RESIZE_SIZE))
                wrist = image_tools.convert_to_uint8(image_tools.resize_with_pad(wrist, RESIZE_SIZE, RESIZE_SIZE))
                if not plan:
                    element = {"observation/image": img, "observation/wrist_image": wrist,
                               "observation/state": np.concatenate((obs["robot0_eef_pos"],
                                                                    quat_to_axis_angle(obs["robot0_eef_quat"]),
                                                                    obs["robot0_gripper_qpos"])),
                               "prompt": "pick up the black bowl and place it on the plate"}
                    chunk = client.infer(element)["actions"]
                    calls += 1
                    assert len(chunk) >= REPLAN_STEPS, f"replan every {REPLAN_STEPS}, chunk {len(chunk)}"
                    plan.extend(chunk[:REPLAN_STEPS])
                action = plan.popleft()
                obs, _, done, _ = env.step(action.tolist())
                t += 1
            except Exception as exc:  # the example logs and ends the episode
                caught.append(str(exc)[-400:])
                break
        steps.append(t)
    meta = client.get_server_metadata()
    print(json.dumps({"calls": calls, "caught": caught, "steps": steps, "markers": markers,
                      "meta": {k: meta.get(k) for k in ("chunk", "image_size", "replan_steps_max", "image_resize")}}))


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]))
