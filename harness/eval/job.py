"""The submitit-callable evaluation job the sweep engine dispatches, one per protocol entry."""

from __future__ import annotations

from typing import Any

from harness.config import from_dict
from harness.config_schema import RunConfig


class EvalJob:
    """EvalJob(config, checkpoint_dir, eval_seed, device_slot, out_dir, tags)() -> run id.

    `config` is a RunConfig as a plain dict (config_to_dict). Re-calling it after a kill resumes
    from the finished episodes; calling it on a complete evaluation returns at once.
    """

    def __init__(self, config: dict[str, Any], checkpoint_dir: str, eval_seed: int, device_slot: str, out_dir: str,
                 tags: dict[str, Any] | None = None):
        self.config = config
        self.checkpoint_dir = str(checkpoint_dir)
        self.eval_seed = int(eval_seed)
        self.device_slot = str(device_slot)
        self.out_dir = str(out_dir)
        self.tags = dict(tags or {})

    def __call__(self) -> str:
        from harness.eval.runner import evaluate

        cfg = from_dict(RunConfig, self.config)
        # the seed and slot are the EvalRecord's own fields; tags say which sweep/cell/study it serves
        return evaluate(cfg, self.checkpoint_dir, self.eval_seed, self.device_slot, self.out_dir, tags=self.tags)

    def checkpoint(self, *args, **kwargs):
        import submitit

        # preempted or timed out: the same job resumes from the episodes already on disk
        return submitit.helpers.DelayedSubmission(EvalJob(self.config, self.checkpoint_dir, self.eval_seed,
                                                          self.device_slot, self.out_dir, self.tags))

    def __repr__(self) -> str:
        return f"EvalJob({self.checkpoint_dir!r}, seed={self.eval_seed}, slot={self.device_slot!r})"
