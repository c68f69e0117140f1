"""Pre-flight for the SLURM backend: every distinct job shape of a plan is put to the cluster with
`sbatch --test-only` (the very script submitit would submit, so nothing is queued) before anything
is submitted. A refusal is one line naming the stage, the slot and SLURM's reason."""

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
