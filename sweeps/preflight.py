"""Pre-flight: every job of a plan is checked before anything is written or submitted.

`check_shapes` (every backend) refuses a job shape that would fail inside its job: an effective batch
that does not divide across the training's ranks (train.batch_size = per_device_batch x ranks x
accumulation), more tasks on a node than it has GPUs for, an evaluation that its spec gives less time
or memory than its benchmark's episodes need (the plan of its node or the worst-case budget: sweeps.eval_sizing). `check_cluster` (SLURM) puts every
distinct job shape to the cluster with `sbatch --test-only` (the very script submitit would submit, so
nothing is queued). A refusal is one line naming the stage, the cell or slot, and what would be right."""

from __future__ import annotations

import json
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from sweeps.graph import Graph
from sweeps.spec import SpecError


def sbatch_script(res: dict[str, Any], name: str, settings: dict[str, Any], folder: str) -> str:
    """The batch script submitit writes for a job with these resources."""
    import submitit
    from submitit.slurm.slurm import _make_sbatch_string

    from sweeps.slurm import executor_params

    ex = submitit.AutoExecutor(folder=folder, cluster="slurm", slurm_max_num_timeout=int(settings.get("requeue", 3)))
    ex.update_parameters(**executor_params(res, name, [], settings))
    return _make_sbatch_string(command="true", folder=folder, **ex._executor.parameters)


def _world(res: dict[str, Any]) -> int:
    """Ranks of a job: one process per task, on every node."""
    return int(res.get("tasks_per_node") or 1) * int(res.get("nodes") or 1)


def check_shapes(graph: Graph, cell_names: dict[str, str] | None = None,
                 spec_resources: dict[str, dict[str, Any]] | None = None) -> int:
    """Refuse (SpecError) a job that cannot run as planned; returns the jobs checked. An evaluation's
    budget is checked where the spec sizes it (`resources.eval`): a profile's defaults are generic."""
    from types import SimpleNamespace

    from harness.errors import ConfigError
    from harness.train.schedule import accumulation_steps

    names = cell_names or {}
    for n in graph.order():
        where = f"pre-flight: stage {n.stage}, cell {names.get(n.cells[0], n.cells[0])}"
        res = n.resources
        tasks, gpus = int(res.get("tasks_per_node") or 1), int(res.get("gpus") or 0)
        if gpus and tasks > gpus:
            raise SpecError(f"{where}: {tasks} tasks per node but {gpus} GPUs per node; each task needs a GPU "
                            f"(set tasks_per_node <= gpus)")
        if n.stage == "train":
            # the config's train section as the rule reads it (a RunConfig per job costs a 10^4-cell plan seconds)
            cfg = SimpleNamespace(train=SimpleNamespace(**n.kwargs["config"]["train"]))
            try:
                accumulation_steps(cfg, _world(res))
            except ConfigError as exc:
                raise SpecError(f"{where}: {exc} ({_world(res)} ranks: tasks_per_node x nodes); "
                                "set train.batch_size or train.per_device_batch so that it divides") from None
        elif n.stage == "eval" and (spec_resources or {}).get("eval"):
            _check_eval_budget(where + f", slot {n.slot}", n.kwargs["config"], res, n.kwargs.get("sizing"))
    return len(graph.nodes)


def _check_eval_budget(where: str, config: dict[str, Any], res: dict[str, Any], sizing: dict[str, Any] | None) -> None:
    """An evaluation's time and memory against what its episodes need at the job's cores (the paper
    benchmarks only, whose jobs are sized: sweeps.eval_sizing; the others have no step budget)."""
    from sweeps.resources import eval_budget

    if sizing is None or not ("time_min" in res or "mem_gb" in res):
        return
    bench, cpus = config["data"]["benchmark"], int(res.get("cpus") or 1)
    minutes = max(1, int(sizing["predicted_min"] + 0.999))
    source = ("the plan of its node, sweeps.eval_sizing" if sizing["source"] == "plan"
              else "sweeps.resources.eval_budget")
    if "time_min" in res and int(res["time_min"]) < minutes:
        raise SpecError(f"{where}: time_min={res['time_min']} is below the {minutes} min that "
                        f"{config['eval']['episodes_per_task']} episodes per task of {bench} need on {cpus} cores "
                        f"if every episode runs to its step limit ({source}); raise time_min or cpus")
    need = eval_budget(bench, cpus)
    if "mem_gb" in res and float(res["mem_gb"]) < need["mem_gb"]:
        raise SpecError(f"{where}: mem_gb={res['mem_gb']} is below the {need['mem_gb']} GB an evaluation with "
                        f"{cpus} simulator processes and the policy needs; raise mem_gb")


def _summary(res: dict[str, Any]) -> str:
    return " ".join(f"{k}={v}" for k, v in sorted(res.items()))


def check_cluster(graph: Graph, settings: dict[str, Any]) -> int:
    """Refuse the plan (SpecError) if SLURM would refuse one of its jobs; returns the shapes checked."""
    shapes: dict[str, tuple[str, str | None, dict[str, Any]]] = {}
    for n in graph.order():
        shapes.setdefault(json.dumps([n.stage, n.slot, n.resources], sort_keys=True), (n.stage, n.slot, n.resources))
    with tempfile.TemporaryDirectory(prefix="thaw-preflight-") as tmp:
        for i, (stage, slot, res) in enumerate(shapes.values()):
            script = Path(tmp) / f"job{i}.sh"
            script.write_text(sbatch_script(res, f"thaw-preflight-{stage}", settings, tmp))
            try:
                out = subprocess.run(["sbatch", "--test-only", str(script)], capture_output=True, text=True,
                                     timeout=60)
            except FileNotFoundError:
                raise SpecError("pre-flight: sbatch is not on PATH (the slurm profile needs a SLURM login node)") from None
            except subprocess.TimeoutExpired:
                raise SpecError("pre-flight: `sbatch --test-only` got no answer in 60 s (is slurmctld up?)") from None
            if out.returncode != 0:
                lines = [x for x in (out.stderr + out.stdout).splitlines() if x.strip()]
                reason = (lines[-1] if lines else f"exit status {out.returncode}").split("error: ")[-1].strip()
                raise SpecError(f"pre-flight: stage {stage}, slot {slot or '-'}: SLURM refuses "
                                f"{_summary(res) or 'the default job'}: {reason}")
    return len(shapes)
