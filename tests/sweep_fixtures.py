"""Helpers for the sweep tests: a 4-cell tiny spec written to a temp folder, and waiting on status."""

import time
from pathlib import Path

import yaml

from sweeps.launch import find_manifest
from sweeps.state import node_states

TERMINAL = ("done", "failed", "blocked", "cancelled", "not-submitted")


def write_spec(folder: Path, name="t4", dataset=None, slots=("a100", "rtx5090"), steps=200, extra=None,
               teacher=None, set_extra=None, axes=None) -> Path:
    """4 cells: train.seed {0, 1} x align.weight {0, 0.5}; one shared cache; 2 seeds x 2 slots each."""
    spec = {
        "name": name, "table": "test", "study": "test", "base": "tiny",
        "set": {"align.teacher": "cosmos3-nano", "data.dataset": str(dataset or folder / "ds"),
                "train.steps": steps, "data.benchmark": "tabletop-mini", **(set_extra or {})},
        "axes": axes or {"train.seed": [0, 1], "align.weight": [0.0, 0.5]},
        "protocol": {"seeds": [0, 1], "device_slots": list(slots)},
        "teachers": {"cosmos3-nano": {"weights": str(teacher or folder / "teacher"), "layer": 1}},
        **(extra or {}),
    }
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


def write_profile(folder: Path, max_parallel=2) -> Path:
    path = folder / "local2.yaml"
    path.write_text(yaml.safe_dump({"name": "local2", "backend": "local", "max_parallel": max_parallel,
                                    "slots": {"a100": {}, "rtx5090": {}}}))
    return path


def wait_all(sweep: str, root: Path, timeout: float, until=TERMINAL, poll=0.5) -> dict:
    """Node states once every node is in `until` (or the timeout passes: then fail loudly)."""
    end = time.time() + timeout
    while True:
        _, manifest = find_manifest(sweep, root)
        states = node_states(manifest, root)
        if all(s["state"] in until for s in states.values()):
            return states
        if time.time() > end:
            raise AssertionError(f"sweep {sweep} not finished after {timeout}s: "
                                 f"{ {k: s['state'] for k, s in states.items() if s['state'] not in until} }")
        time.sleep(poll)
