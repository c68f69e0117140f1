"""One trial as a job: train the trial's config, report validation to Optuna, maybe get pruned.

The job runs in its own process (submitit, locally or on SLURM). It opens the study's
storage itself, so intermediate values reach the pruner while it trains; the driver only
asks for parameters and tells final results. A trial's run folder is fixed by its number, and
a lock on it means a resubmitted job (after a driver restart) waits for, then reuses, any
run of the same trial that is still alive: no trial ever has two runs.
"""

from __future__ import annotations

import dataclasses
import fcntl
import os
import socket
from pathlib import Path
from typing import Any

from harness import results
from harness.config import config_to_dict
from harness.train import train
from sweeps.search.algorithms import pruner, sampler
from sweeps.search.spec import load_search_spec
from sweeps.search.storage import open_storage


def trial_dir(root: Path, number: int) -> Path:
    return root / "trials" / f"trial-{number:04d}"


class TrialJob:
    def __init__(self, spec_path: str, root: str, storage: str, study: str, number: int, trial_id: int,
                 params: dict[str, Any]):
        self.spec_path, self.root, self.storage, self.study = spec_path, root, storage, study
        self.number, self.trial_id, self.params = number, trial_id, params

    def __call__(self) -> dict[str, Any]:
        import optuna

        spec = load_search_spec(self.spec_path)
        run = trial_dir(Path(self.root), self.number)
        run.mkdir(parents=True, exist_ok=True)
        with open(run / ".lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when this process ends, however it ends
            study = optuna.load_study(study_name=self.study, storage=open_storage(self.storage),
                                      sampler=sampler(spec), pruner=pruner(spec))
            trial = optuna.trial.Trial(study, self.trial_id)
            # where the trial ran, for the report and for checking a cluster really ran it
            trial.set_user_attr("host", socket.gethostname())
            trial.set_user_attr("slurm_job_id", os.environ.get("SLURM_JOB_ID"))
            trial.set_user_attr("run_dir", str(run))
            cfg = spec.trial_config(self.params, f"{self.study}-trial-{self.number}")
            cfg = dataclasses.replace(cfg, track=dataclasses.replace(
                cfg.track, group=self.study, tags=(*cfg.track.tags, f"trial-{self.number}")))

            def on_validation(step: int, value: float) -> bool:
                trial.report(value, step)
                return trial.should_prune()

            summary = train(cfg, run, on_validation=on_validation, progress=False)
        store = Path(self.root) / "results"
        run_id = f"train-{self.study}-trial-{self.number:04d}"
        results.write_run(store, results.RunRecord(
            run_id=run_id, kind="train", config=config_to_dict(cfg),
            tags={"study": self.study, "trial": self.number, "search": spec.name},
            checkpoint={"id": run_id, "path": summary["final_checkpoint"], "step": summary["steps"]}))
        return {"number": self.number, "value": summary.get(spec.metric), "pruned": bool(summary["stopped_early"]),
                "steps": summary["steps"], "run_dir": str(run)}

    def checkpoint(self, *args, **kwargs):
        import submitit

        return submitit.helpers.DelayedSubmission(self)  # the run folder resumes from its checkpoint
