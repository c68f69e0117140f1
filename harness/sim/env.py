"""A gymnasium-style wrapper over one robosuite task: reset(seed) / step(action) / close().

Observations are what a policy sees: {"images": {view: uint8 HxWx3}, "state": float32[9],
"instruction": str}. The wrapped robosuite env stays reachable as `.robosuite` for the
scripted experts, which read object poses a policy never gets.

Rendering on demand: robosuite renders every camera inside `env.step` (the camera observables
sample once per control step, early in its physics substeps), and on a CPU that is most of a
step's cost. `step(action, render=False)` keeps the observables and their sampling clock
exactly as they are but lets the camera sensors return a blank frame instead of drawing, so a
step that renders gets the very pixels it would have got had every step rendered; its
observation then carries no "images" at all, so nothing can read a blank frame by mistake.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from harness.sim import render, robot_models
from harness.sim.placement import narrow_placement, place_in_regions
from harness.sim.tasks import ACTION_DIM, CONTROL_HZ, VIEW_CAMERAS, VIEWS, check_views, get_task


class SeededRobosuiteEnv:
    """reset(seed) / step / close over a built robosuite env; subclasses build it and define _state.

    Subclass constructors call `_build` with their robot and cameras, then define `_state`.
    """

    def _build(self, spec, views, cameras: bool, image_size: int, max_steps: int | None, *, robot: str,
               view_cameras: dict[str, str], control_hz: int, action_dim: int, no_camera: str) -> None:
        """Build `spec.env_name` for `robot` the same way for every suite (see the comments)."""
        self.spec = spec
        self.views = tuple(views) if cameras else ()
        self.image_size = image_size
        self.max_steps = max_steps or spec.max_steps
        self.control_hz = control_hz
        self.action_dim = action_dim
        render.use_cheap_rendering()
        robot_models.compile_robot_models_on_read()
        import robosuite
        from robosuite.controllers import load_composite_controller_config

        # robosuite logs every controller part it skips (GR1's BASIC config names torso, head and
        # legs the arms-only robot lacks) at each env build; only errors matter here
        logging.getLogger("robosuite_logs").setLevel(logging.ERROR)

        cams = [view_cameras[v] for v in self.views]
        self.robosuite = robosuite.make(
            spec.env_name,
            robots=robot,
            controller_configs=load_composite_controller_config(controller="BASIC", robot=robot),
            has_renderer=False,
            has_offscreen_renderer=bool(cams),
            use_camera_obs=bool(cams),
            camera_names=cams or no_camera,
            camera_heights=image_size,
            camera_widths=image_size,
            control_freq=control_hz,
            # the wrapper owns the step limit; robosuite's horizon only must not end first
            horizon=self.max_steps + 10,
            ignore_done=True,
            hard_reset=False,  # 78 ms instead of 1.8 s per reset; same physics
            reward_shaping=False,
            # the model itself is randomised once at build (Lift's cube size comes from env.rng):
            # a fixed build seed makes every process, and every restart, build the same scene
            seed=0,
            **spec.env_kwargs,
        )
        if spec.placement is not None:
            narrow_placement(self.robosuite, spec.placement)
        if spec.regions:
            place_in_regions(self.robosuite, spec.regions)
        self.view_cameras = view_cameras
        self._rendering = True
        # CPU seconds this env has spent in resets and steps (renders included): what its work cost
        # while it ran, beside what the same work costs alone (harness.sim.limits)
        self.cpu_s = 0.0
        self._render_cameras_on_demand(cams, image_size)
        self.instruction = spec.instructions[0]
        self.raw_obs: dict[str, Any] = {}
        self.t = 0

    def _render_cameras_on_demand(self, cams: list[str], image_size: int) -> None:
        """Wrap each camera's sensor: it draws while `self._rendering`, else returns a blank frame.

        The observable (its sampling clock, corrupter, filter) is untouched, so whether a step
        renders changes nothing but whether its pixels are drawn."""
        from robosuite.utils.observables import sensor

        blank = np.zeros((image_size, image_size, 3), dtype=np.uint8)
        self._rendering = False  # robosuite probes a new sensor once; the probe must not draw
        for cam in cams:
            name = f"{cam}_image"
            draw = self.robosuite._observables[name]._sensor

            @sensor(modality=draw.__modality__)
            def on_demand(obs_cache, draw=draw):
                return draw(obs_cache) if self._rendering else blank

            self.robosuite.modify_observable(name, "sensor", on_demand)
        self._rendering = True

    def reset(self, seed: int, instruction: int | None = None) -> tuple[dict, dict]:
        """Seeded initial state (object placement, joint noise) and instruction phrasing."""
        rng = np.random.default_rng(seed)
        # robosuite's placement samplers and robot reset all hold a reference to env.rng:
        # re-seeding that one Generator in place re-seeds every source of initial randomness.
        self.robosuite.rng.bit_generator.state = np.random.default_rng(rng.integers(2**63)).bit_generator.state
        k = int(rng.integers(len(self.spec.instructions))) if instruction is None else instruction
        self.instruction = self.spec.instructions[k]
        self._rendering = True  # the first observation is always observed
        t0 = time.process_time()
        self.raw_obs = self.robosuite.reset()
        self.t = 0
        obs = self._obs(True)
        self.cpu_s += time.process_time() - t0
        return obs, {"success": False, "seed": seed}

    def step(self, action: np.ndarray, render: bool = True) -> tuple[dict, float, bool, bool, dict]:
        """One control step; `render=False` skips drawing the cameras (the observation has no "images")."""
        t0 = time.process_time()
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self._rendering = render
        try:
            self.raw_obs, _, _, _ = self.robosuite.step(action)
        finally:
            self._rendering = True
        self.t += 1
        success = bool(self.robosuite._check_success())
        truncated = not success and self.t >= self.max_steps
        obs = self._obs(render)
        self.cpu_s += time.process_time() - t0
        return obs, float(success), success, truncated, {"success": success}

    def close(self) -> None:
        self.robosuite.close()

    def object_position(self) -> np.ndarray | None:
        """World position (3) of the object the task moves, which a policy never observes; None
        where the task names none."""
        key = self.spec.moved_object
        return np.asarray(self.raw_obs[key], dtype=np.float32).copy() if key else None

    def _obs(self, render: bool) -> dict:
        obs = {"state": self._state().astype(np.float32), "instruction": self.instruction}
        if render:
            # robosuite renders in OpenGL convention (bottom row first); flip to the usual top-first
            obs["images"] = {v: np.ascontiguousarray(self.raw_obs[f"{self.view_cameras[v]}_image"][::-1])
                             for v in self.views}
        return obs

    def _state(self) -> np.ndarray:
        raise NotImplementedError


class TabletopEnv(SeededRobosuiteEnv):
    def __init__(self, task: str, image_size: int = 64, views: tuple[str, ...] = VIEWS, cameras: bool = True,
                 max_steps: int | None = None):
        spec = get_task(task)
        check_views(views)
        self._build(spec, views, cameras, image_size, max_steps, robot="Panda", view_cameras=VIEW_CAMERAS,
                    control_hz=CONTROL_HZ, action_dim=ACTION_DIM, no_camera="agentview")

    def _state(self) -> np.ndarray:
        o = self.raw_obs
        return np.concatenate([o["robot0_eef_pos"], o["robot0_eef_quat"], o["robot0_gripper_qpos"]])
