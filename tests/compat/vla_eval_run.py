"""Run inside the vla-eval environment (not the harness): vla-eval's own Connection, its
synchronous episode runner and its result collector against `thaw serve --protocol vla-eval`, with a
stand-in LIBERO benchmark (LIBERO's observation keys, 256-pixel images sent as vla-eval's PNG maps).

    python vla_eval_run.py PORT OUT_JSON
Writes the benchmark result as vla-eval's orchestrator does ({collector result, server_info}) and
prints one JSON line: the hello, the actions' shapes, and the error a bad observation got."""

import asyncio
import json
import sys

import numpy as np
from vla_eval.benchmarks.base import StepBenchmark, StepResult
from vla_eval.connection import Connection
from vla_eval.results.collector import ResultCollector
from vla_eval.runners.sync_runner import SyncEpisodeRunner

RESOLUTION, MAX_STEPS = 256, 12


class StandInLibero(StepBenchmark):
    """LIBERO's observation keys; an episode succeeds once the policy has acted 10 times."""

    def __init__(self, send_wrist_image=False, send_state=False, drop_state=False):
        super().__init__()
        self.send_wrist_image, self.send_state, self.drop_state = send_wrist_image, send_state, drop_state
        self.actions = []
        self.rng = np.random.default_rng(0)

    def get_tasks(self):
        return [{"name": "put the bowl on the plate"}, {"name": "open the drawer"}]

    def reset(self, task):
        self.t = 0
        return self._raw()

    def _raw(self):
        return {"agentview_image": self.rng.integers(0, 256, (RESOLUTION, RESOLUTION, 3), dtype=np.uint8),
                "robot0_eye_in_hand_image": self.rng.integers(0, 256, (RESOLUTION, RESOLUTION, 3), dtype=np.uint8)}

    def step(self, action):
        a = np.asarray(action["actions"])
        self.actions.append(list(a.shape))
        self.t += 1
        return StepResult(obs=self._raw(), reward=0.0, done=self.t >= 10, info={})

    def make_obs(self, raw, task):
        obs = {"images": {"agentview": raw["agentview_image"]}, "task_description": task["name"]}
        if self.send_wrist_image:
            obs["images"]["wrist"] = raw["robot0_eye_in_hand_image"]
        if self.send_state and not self.drop_state:
            obs["states"] = self.rng.normal(size=8).astype(np.float64)
        return obs

    def get_step_result(self, step_result):
        return {"success": bool(step_result.done)}

    def get_metadata(self):
        return {"max_steps": MAX_STEPS}


async def main(port, out):
    conn = Connection(f"ws://127.0.0.1:{port}", timeout=120)
    await conn.connect(benchmark="standin_libero")
    params = conn.server_info.get("observation_params", {})  # what vla-eval's orchestrator merges in
    bench = StandInLibero(**params)
    runner = SyncEpisodeRunner()
    collector = ResultCollector("standin_libero", metric_keys={"success": "mean"})
    error = None
    for task in bench.get_tasks():
        for ep in range(2):
            bench.drop_state = task["name"] == "open the drawer" and ep == 1  # one episode the server refuses
            try:
                res = await runner.run_episode(bench, task, conn, max_steps=MAX_STEPS)
                res["episode_id"] = ep
            except RuntimeError as exc:  # as vla-eval's orchestrator records an episode that failed
                error = str(exc)
                res = {"episode_id": ep, "metrics": {"success": False},
                       "failure_reason": getattr(exc, "phase", "model_act"), "failure_detail": error}
            collector.record(task["name"], res)
    result = {**collector.get_benchmark_result(config={"params": {"seed": 3, "suite": "standin"}}),
              "server_info": conn.server_info}
    with open(out, "w") as f:
        json.dump(result, f, default=str)
    await conn.close()
    print(json.dumps({"hello": {k: conn.server_info.get(k) for k in ("protocol_version", "model_server",
                                                                      "observation_params")},
                      "shapes": sorted({tuple(s) for s in bench.actions}), "n_actions": len(bench.actions),
                      "error": error}))


if __name__ == "__main__":
    asyncio.run(main(int(sys.argv[1]), sys.argv[2]))
