"""Perturbations as evaluation variants: the robustness axis the paper motivates but does not table.

Each variant changes only what the policy sees, never the task's physics, so a success-rate drop
measures visual robustness:
  camera      the third-person camera moved by a few centimetres
  lighting    the scene's lights dimmed and tinted
  distractor  extra visual-only objects (no collision) on the table
A variant is part of the evaluation's identity (its run id and records), like the seed.
"""

from __future__ import annotations

import contextlib
import xml.etree.ElementTree as ET

import numpy as np

from harness.errors import ThawError, did_you_mean

PERTURBATIONS = ("none", "camera", "lighting", "distractor")
CAMERA_SHIFT = np.array([0.05, -0.05, 0.04])  # metres, world frame
LIGHT_DIFFUSE_SCALE = np.array([0.55, 0.45, 0.35])  # dimmer and warmer
DISTRACTORS = (  # (offset from the table centre or first bin, half size, rgba)
    ((0.12, 0.20, 0.03), (0.025, 0.025, 0.025), "0.15 0.3 0.9 1"),
    ((-0.10, -0.22, 0.03), (0.02, 0.03, 0.03), "0.95 0.85 0.1 1"),
)


def check_perturbation(name: str) -> str:
    if name not in PERTURBATIONS:
        hint = did_you_mean(name, PERTURBATIONS)
        raise ThawError(f"unknown perturbation '{name}'{hint}; valid: {', '.join(PERTURBATIONS)}")
    return name


@contextlib.contextmanager
def _distractors_in_model(env_name: str):
    """While building the env, append visual-only bodies to its MJCF before it is compiled."""
    from robosuite.environments.base import REGISTERED_ENVS

    cls = REGISTERED_ENVS[env_name]
    original = cls._load_model

    def load_model(self):
        original(self)
        anchor = np.asarray(getattr(self, "table_offset", None) if hasattr(self, "table_offset")
                            else self.bin1_pos, dtype=float)
        for i, (offset, half, rgba) in enumerate(DISTRACTORS):
            pos = anchor + np.asarray(offset) + [0, 0, half[2]]
            body = ET.SubElement(self.model.worldbody, "body", name=f"thaw_distractor{i}",
                                 pos=" ".join(f"{v:.4f}" for v in pos))
            # contype/conaffinity 0: seen by the cameras, never touched by the robot or objects
            ET.SubElement(body, "geom", name=f"thaw_distractor{i}_g", type="box", size=" ".join(map(str, half)),
                          rgba=rgba, contype="0", conaffinity="0", group="1")

    cls._load_model = load_model
    try:
        yield
    finally:
        cls._load_model = original


def make_env(task: str, perturbation: str = "none", benchmark: str = "tabletop-mini", **kwargs):
    """A TabletopEnv of `task` with the perturbation applied (the model edits persist over resets).
    Other simulated suites (gr1-tabletop) have no perturbation variants: only "none"."""
    from harness.sim.env import TabletopEnv
    from harness.sim.tasks import get_task

    check_perturbation(perturbation)
    if benchmark != "tabletop-mini":
        from harness.sim.registry import get_benchmark

        if perturbation != "none":
            raise ThawError(f"eval.perturbation={perturbation} exists only for tabletop-mini, not {benchmark}")
        bench = get_benchmark(benchmark)
        if kwargs.get("views") and not set(kwargs["views"]) <= set(bench.views):
            kwargs["views"] = bench.views[:1]  # a scripted actor's video view: the suite's first camera
        return bench.make_env(task, **kwargs)
    spec = get_task(task)
    with _distractors_in_model(spec.env_name) if perturbation == "distractor" else contextlib.nullcontext():
        env = TabletopEnv(task, **kwargs)
    model = env.robosuite.sim.model
    if perturbation == "camera":
        cam = model.camera_name2id("agentview")
        model.cam_pos[cam] = model.cam_pos[cam] + CAMERA_SHIFT
    elif perturbation == "lighting":
        model.light_diffuse[:] = model.light_diffuse * LIGHT_DIFFUSE_SCALE
        model.light_specular[:] = model.light_specular * 0.5
    env.perturbation = perturbation
    return env
