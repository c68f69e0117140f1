"""Scripted GR1 experts: Cartesian waypoints for one hand, solved by the arm's OSC (task-space IK).

The Fourier hand grasps sideways: its palm faces the body's midline, the fingers point forward
and curl inwards, the thumb closes from above. So a grasp puts the hand site beside the object
(outboard, behind it by the finger length) and slides in; the grasp offsets below were found by
a sweep over offsets (every cell within ~1 cm of them lifted the cube). The idle arm holds still.
Noise, as for the Panda experts: per-episode waypoint/gain jitter, Gaussian noise per command.
"""

from __future__ import annotations

import numpy as np

from harness.sim.gr1 import LEFT_ARM, LEFT_HAND, RIGHT_ARM, RIGHT_HAND

OPEN, CLOSE = -1.0, 1.0
# hand site relative to the cube centre at grasp, per hand: the centres of the regions where a
# sweep over offsets (6 seeds per cell, with noise) lifted every time; the hands are not mirror-exact
GRASP_OFFSET = {"right": np.array([-0.07, -0.04, 0.024]), "left": np.array([-0.08, 0.035, 0.027])}
SLIDE_IN = 0.05  # the approach starts this far outboard of the grasp pose


class GR1Expert:
    def __init__(self, env, seed: int, noise: float = 0.05, side: str = "right"):
        self.env = env
        self.rng = np.random.default_rng(seed)
        self.noise = noise
        self.side = side
        self.sign = 1.0 if side == "right" else -1.0  # mirrors y offsets for the left hand
        rs = env.robosuite
        base = rs.sim.model.body_name2id(rs.robots[0].robot_model.root_body)
        self.world_to_base = rs.sim.data.body_xmat[base].reshape(3, 3).T.copy()
        self.gain = 10.0 * self.rng.uniform(0.8, 1.2)
        self.offset = GRASP_OFFSET[side] + self.rng.uniform(-0.006, 0.006, 3)
        self.close_steps = int(self.rng.integers(18, 24))
        self.phase, self.t_phase, self.memo = 0, 0, {}
        self.arm, self.hand = (RIGHT_ARM, RIGHT_HAND) if side == "right" else (LEFT_ARM, LEFT_HAND)

    def eef(self, obs: dict) -> np.ndarray:
        return obs[f"robot0_{self.side}_eef_pos"]

    def _next(self) -> None:
        self.phase, self.t_phase = self.phase + 1, 0

    def move(self, obs: dict, target: np.ndarray, grip: float) -> tuple[np.ndarray, float]:
        err = target - self.eef(obs)
        a = np.zeros(24)
        a[self.arm][:3] = np.clip(self.gain * (self.world_to_base @ err), -1, 1) + self.rng.normal(0, self.noise, 3)
        a[self.hand] = grip
        a[LEFT_HAND if self.side == "right" else RIGHT_HAND] = OPEN  # the idle hand stays open
        return np.clip(a, -1, 1), float(np.linalg.norm(err))

    def act(self, obs: dict) -> np.ndarray:
        self.t_phase += 1
        return self.policy(obs)

    def pick(self, obs: dict, obj: np.ndarray) -> np.ndarray | None:
        """Phases 0-2: beside the object, slide in, close. None once it is held."""
        grasp = obj + self.offset
        if self.phase == 0:  # outboard and a little above the grasp pose, hand open
            a, e = self.move(obs, grasp + [0, -self.sign * SLIDE_IN, 0.03], OPEN)
            if e < 0.012 or self.t_phase > 50:
                self._next()
            return a
        if self.phase == 1:  # slide in around the object
            a, e = self.move(obs, grasp, OPEN)
            if e < 0.006 or self.t_phase > 30:
                self._next()
            return a
        if self.phase == 2:  # close the hand in place
            a, _ = self.move(obs, grasp, CLOSE)
            if self.t_phase >= self.close_steps:
                self.memo["grip_offset"] = self.eef(obs) - obj
                self._next()
            return a
        return None

    def policy(self, obs: dict) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class GR1LiftExpert(GR1Expert):
    def policy(self, obs):
        a = self.pick(obs, obs["cube_pos"])
        if a is None:
            eef = self.eef(obs)
            self.memo.setdefault("lift_z", eef[2] + 0.15)
            a, _ = self.move(obs, np.array([eef[0], eef[1], self.memo["lift_z"]]), CLOSE)
        return a


class GR1StackExpert(GR1Expert):
    def policy(self, obs):
        a = self.pick(obs, obs["cubeA_pos"])
        if a is not None:
            return a
        cube_b = obs["cubeB_pos"]
        # cubeA's centre on cubeB's top face: half sizes 0.025 + 0.02, and a little clearance
        place = cube_b + [0, 0, 0.047] + self.memo["grip_offset"]
        eef = self.eef(obs)
        if self.phase == 3:  # up, clear of cubeB
            a, e = self.move(obs, np.array([eef[0], eef[1], cube_b[2] + 0.12]), CLOSE)
            if e < 0.02 or self.t_phase > 30:
                self._next()
        elif self.phase == 4:  # above cubeB
            a, e = self.move(obs, place + [0, 0, 0.04], CLOSE)
            if e < 0.01 or self.t_phase > 60:
                self._next()
        elif self.phase == 5:  # down onto it
            a, e = self.move(obs, place, CLOSE)
            if e < 0.006 or self.t_phase > 30:
                self._next()
        elif self.phase == 6:  # open the hand
            a, _ = self.move(obs, place, OPEN)
            if self.t_phase >= 10:
                self._next()
        else:  # back out the way the hand came in, then up: the check wants the hand off the cube
            a, _ = self.move(obs, place + [0, -self.sign * 0.06, 0.06], OPEN)
        return a


def make_expert(task: str, env, seed: int, noise: float = 0.05) -> GR1Expert:
    if task == "stack-cube":
        return GR1StackExpert(env, seed, noise, "right")
    return GR1LiftExpert(env, seed, noise, "left" if task.endswith("left") else "right")
