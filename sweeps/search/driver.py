"""The ask-and-tell driver: keeps `workers` trials in flight until `trials` have finished.

State lives in two places, both on disk: the Optuna storage (every trial, its parameters,
intermediate values and final state) and `search.json` (which spec, which storage), so a
driver killed at any point is restarted with the same command and continues: trials the
storage still shows as running are submitted again under their own number and run folder
(the trial job's lock makes that reuse any run still alive), and no trial is asked twice.
Finished = complete or pruned; failed trials are recorded as failed and replaced, up to
`max_failures`.
"""

from __future__ import annotations

import gc
import time
from pathlib import Path
from typing import Any

from harness.errors import ThawError
from harness.io import atomic_write_json
from sweeps.search.algorithms import pruner, sampler
from sweeps.search.spec import SearchSpec
from sweeps.search.storage import open_storage, storage_url
from sweeps.search.trial import TrialJob

MANIFEST = "search.json"


def _suggest(trial, spec: SearchSpec) -> dict[str, Any]:
    out = {}
    for p in spec.space:
        if p.type == "categorical":
            out[p.key] = trial.suggest_categorical(p.key, list(p.choices))
        elif p.type == "int":
            out[p.key] = trial.suggest_int(p.key, p.low, p.high, step=int(p.step or 1), log=p.log)
        else:
            out[p.key] = trial.suggest_float(p.key, p.low, p.high, step=p.step, log=p.log)
    return out


def make_executor(profile, folder: Path):
    import submitit

    if profile.backend == "slurm":
        from sweeps.slurm import executor_params

        ex = submitit.AutoExecutor(folder=str(folder), cluster="slurm")
        ex.update_parameters(**executor_params(profile.resources("train"), "thaw-search", []))
        return ex
    ex = submitit.LocalExecutor(folder=str(folder))
    # LocalExecutor's own limit is 2 minutes (USR2 at 90 s, then a requeue that starts the trial over):
    # a trial gets the profile's train time, as the sweep runner gives its stages
    ex.update_parameters(timeout_min=local_timeout_min(profile))
    return ex


def local_timeout_min(profile) -> int:
    """The wall-clock limit (minutes) of one trial on the local backend: the profile's train stage."""
    return int(profile.resources("train").get("time_min", 60))


def open_study(spec: SearchSpec, root: Path):
    import optuna

    root.mkdir(parents=True, exist_ok=True)
    manifest = root / MANIFEST
    url, storage_class = storage_url(spec.storage, root)
    if not manifest.is_file():
        atomic_write_json(manifest, {"spec": spec.path, "study": spec.name, "storage": url,
                                     "storage_class": storage_class})
    study = optuna.create_study(study_name=spec.name, storage=open_storage(url, storage_class), sampler=sampler(spec),
                                pruner=pruner(spec), direction=spec.direction, load_if_exists=True)
    return study, url


def run_search(spec: SearchSpec, root: str | Path, profile, poll_s: float = 0.5, timeout_s: float | None = None,
               log=print):
    """Run (or continue) the study until `spec.trials` trials are complete or pruned."""
    import optuna
    from optuna.trial import TrialState

    root = Path(root)
    study, url = open_study(spec, root)
    executor = make_executor(profile, root / "submitit")
    jobs: dict[int, Any] = {}

    def submit(frozen) -> None:
        job = executor.submit(TrialJob(spec.path, str(root), url, spec.name, frozen.number, frozen._trial_id,
                                       dict(frozen.params)))
        jobs[frozen.number] = job
        log(f"trial {frozen.number}: submitted {dict(frozen.params)} (job {job.job_id})")

    for frozen in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        submit(frozen)  # left running by a driver that stopped: same number, same folder
    deadline = None if timeout_s is None else time.time() + timeout_s

    def count(*states) -> int:
        return len(study.get_trials(deepcopy=False, states=states))

    while True:
        finished = count(TrialState.COMPLETE, TrialState.PRUNED)
        if finished >= spec.trials and not jobs:
            break
        if count(TrialState.FAIL) > spec.max_failures:
            raise ThawError(f"search {spec.name}: more than {spec.max_failures} trials failed; see {root / 'submitit'}")
        while len(jobs) < spec.workers and finished + len(jobs) < spec.trials:
            trial = study.ask()
            _suggest(trial, spec)
            submit(study.get_trials(deepcopy=False)[trial.number])
        for number, job in list(jobs.items()):
            if not job.done():
                continue
            del jobs[number]
            try:
                out = job.result()
            except Exception as exc:  # the job's traceback is in its submitit log
                study.tell(number, state=TrialState.FAIL)
                log(f"trial {number}: failed ({type(exc).__name__}); log in {root / 'submitit'}")
                continue
            if out["pruned"]:
                study.tell(number, state=TrialState.PRUNED)
                log(f"trial {number}: pruned after {out['steps']} steps")
            elif out["value"] is None:
                study.tell(number, state=TrialState.FAIL)
                log(f"trial {number}: no {spec.metric} reported (set train.val_fraction and train.val_every)")
            else:
                study.tell(number, out["value"])
                log(f"trial {number}: {spec.metric}={out['value']:.5f} after {out['steps']} steps")
        if deadline is not None and time.time() > deadline:
            raise ThawError(f"search {spec.name}: timed out with {len(jobs)} trials still running")
        time.sleep(poll_s)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    # a finished submitit job sits in a reference cycle (and in this frame, which outlives the call):
    # freed here, not at interpreter shutdown, where LocalJob.__del__ runs with the modules it
    # needs already torn down and prints a traceback
    job = None  # noqa: F841
    gc.collect()
    return study
