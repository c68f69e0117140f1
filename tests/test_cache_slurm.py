"""A cache job with N tasks on the real SLURM test cluster: each task builds one shard, rank 0 merges.
The merged cache is byte-identical to the one-process build."""

import json
from pathlib import Path

import pytest
from sweep_fixtures import wait_all, write_spec
from test_sweeps_slurm import REAL, assets, cluster  # noqa: F401  (module fixtures, shared)

from sweeps.launch import launch
from sweeps.manifest import read_manifest
from sweeps.stages import CacheStage

pytestmark = pytest.mark.slurm


def test_a_two_task_cache_job_builds_shards_and_merges_them(cluster, assets, tmp_path):  # noqa: F811
    spec = write_spec(tmp_path, name="cache2", dataset=assets / "ds", steps=2, teacher=assets / "teacher",
                      axes={"align.weight": [0.5]}, set_extra={"track.wandb": "disabled"},
                      extra={"resources": {"cache": {"tasks_per_node": 2, "cpus": 1}}})
    root = tmp_path / "slurm"
    launch(spec, "slurm", root, REAL)
    states = wait_all("cache2", root, timeout=600)
    manifest = read_manifest(root / "cache2" / "manifest.json")
    (ckey,) = [k for k in manifest["nodes"] if k.startswith("cache/")]
    assert states[ckey]["state"] == "done", states
    kwargs = manifest["nodes"][ckey]["kwargs"]
    marker = json.loads(Path(manifest["nodes"][ckey]["done_file"]).read_text())
    assert marker["result"]["shards"] == 2, marker  # written by rank 0, after its merge
    merged = Path(kwargs["out"])
    assert not merged.with_name(f"{merged.name}.shards").exists()  # shards freed after the merge
    one = CacheStage(**{**kwargs, "out": str(tmp_path / "one")})()  # the same stage in one process
    for name in ("features.bin", "index.npy", "meta.json"):
        assert (merged / name).read_bytes() == (Path(one["cache"]) / name).read_bytes(), name
