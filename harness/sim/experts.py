"""Scripted experts: phase machines over privileged object poses, with mild noise.

Each expert reads object positions from the robosuite observation (a policy never sees them)
and steers the end effector with proportional control of the OSC_POSE position deltas. Noise
makes demonstrations differ: per-episode jitter of the waypoints and gains, and small Gaussian
noise on every translation command. The executed (noisy) action is what gets recorded, so the
dataset is exactly consistent with its own trajectories.
"""

from __future__ import annotations

import numpy as np

OPEN, CLOSE = -1.0, 1.0


def _planar_angle(quat_xyzw: np.ndarray) -> float:
    """Heading of a body's x axis in the world xy plane."""
    x, y, z, w = quat_xyzw
    # first column of the rotation matrix of the quaternion
    return float(np.arctan2(2 * (x * y + z * w), 1 - 2 * (y * y + z * z)))


def _wrap(angle: float, period: float) -> float:
    return float((angle + period / 2) % period - period / 2)


class Expert:
    """Base: a list of phases, each a target and a test for moving on."""

    def __init__(self, env, seed: int, noise: float = 0.05):
        self.env = env
        self.rng = np.random.default_rng(seed)
        self.noise = noise
        rs = env.robosuite
        base = rs.sim.model.body_name2id(rs.robots[0].robot_model.root_body)
        # OSC deltas are given in the robot base frame: world errors are rotated into it
        self.world_to_base = rs.sim.data.body_xmat[base].reshape(3, 3).T.copy()
        self.gain = 10.0 * self.rng.uniform(0.8, 1.2)
        self.phase, self.t_phase, self.memo = 0, 0, {}

    def _next(self) -> None:
        self.phase, self.t_phase = self.phase + 1, 0

    def move(self, eef: np.ndarray, target: np.ndarray, grip: float, yaw_error: float = 0.0):
        err = target - eef
        a = np.zeros(7)
        a[:3] = np.clip(self.gain * (self.world_to_base @ err), -1, 1)
        a[:3] += self.rng.normal(0, self.noise, 3)
        a[5] = np.clip(1.5 * yaw_error, -1, 1)
        a[6] = grip
        return np.clip(a, -1, 1), float(np.linalg.norm(err))

    def yaw_error(self, obs: dict, object_quat: np.ndarray) -> float:
        """Gripper-to-cube heading error, modulo the cube's 90 degree symmetry."""
        return _wrap(_planar_angle(object_quat) - _planar_angle(obs["robot0_eef_quat"]), np.pi / 2)

    def act(self, obs: dict) -> np.ndarray:
        self.t_phase += 1
        return self.policy(obs)

    def policy(self, obs: dict) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class PickExpert(Expert):
    """Approach above an object, descend, close; subclasses say where to carry it."""

    object_key = "cube_pos"
    object_quat_key: str | None = "cube_quat"

    def __init__(self, env, seed: int, noise: float = 0.05):
        super().__init__(env, seed, noise)
        self.hover = self.rng.uniform(0.06, 0.10)
        self.grasp_dz = self.rng.uniform(-0.008, 0.0)
        self.close_steps = int(self.rng.integers(10, 14))

    def pick(self, obs: dict) -> np.ndarray | None:
        """Actions of the pick phases (0-2); None once the object is held."""
        eef, obj = obs["robot0_eef_pos"], obs[self.object_key]
        yaw = self.yaw_error(obs, obs[self.object_quat_key]) if self.object_quat_key else 0.0
        grasp = obj + [0, 0, self.grasp_dz]
        if self.phase == 0:  # above the object, gripper open, turning to the object's faces
            a, e = self.move(eef, obj + [0, 0, self.hover], OPEN, yaw)
            if (e < 0.012 and abs(yaw) < 0.05) or self.t_phase > 60:
                self._next()
            return a
        if self.phase == 1:  # straight down
            a, e = self.move(eef, grasp, OPEN, yaw)
            if e < 0.006 or self.t_phase > 40:
                self._next()
            return a
        if self.phase == 2:  # close in place
            a, _ = self.move(eef, grasp, CLOSE)
            if self.t_phase >= self.close_steps:
                self.memo["grip_offset"] = eef - obj
                self._next()
            return a
        return None


class LiftExpert(PickExpert):
    def policy(self, obs):
        a = self.pick(obs)
        if a is None:  # straight up
            eef = obs["robot0_eef_pos"]
            self.memo.setdefault("lift_z", eef[2] + 0.15)
            a, _ = self.move(eef, np.array([eef[0], eef[1], self.memo["lift_z"]]), CLOSE)
        return a


class StackExpert(PickExpert):
    object_key, object_quat_key = "cubeA_pos", "cubeA_quat"

    def policy(self, obs):
        a = self.pick(obs)
        if a is not None:
            return a
        eef, cube_b = obs["robot0_eef_pos"], obs["cubeB_pos"]
        # cubeA centre on cubeB's top face: half sizes 0.025 (B) + 0.02 (A), plus clearance
        place = cube_b + [0, 0, 0.047] + self.memo["grip_offset"]
        if self.phase == 3:  # lift clear of cubeB's height first
            target = np.array([eef[0], eef[1], cube_b[2] + 0.12])
            a, e = self.move(eef, target, CLOSE)
            if e < 0.02 or self.t_phase > 30:
                self._next()
        elif self.phase == 4:  # carry above cubeB
            a, e = self.move(eef, place + [0, 0, 0.05], CLOSE)
            if e < 0.01 or self.t_phase > 60:
                self._next()
        elif self.phase == 5:  # lower onto it
            a, e = self.move(eef, place, CLOSE)
            if e < 0.006 or self.t_phase > 30:
                self._next()
        elif self.phase == 6:  # release
            a, _ = self.move(eef, place, OPEN)
            if self.t_phase >= 8:
                self._next()
        else:  # back off upwards
            a, _ = self.move(eef, place + [0, 0, 0.1], OPEN)
        return a


class CanToBinExpert(PickExpert):
    object_key, object_quat_key = "Can_pos", None

    def policy(self, obs):
        a = self.pick(obs)
        if a is not None:
            return a
        rs = self.env.robosuite
        eef = obs["robot0_eef_pos"]
        bin_xy = rs.target_bin_placements[rs.object_id][:2]
        carry_z = rs.bin2_pos[2] + 0.25
        drop = np.array([bin_xy[0], bin_xy[1], rs.bin2_pos[2] + 0.15])
        if self.phase == 3:  # up out of the first bin
            a, e = self.move(eef, np.array([eef[0], eef[1], carry_z]), CLOSE)
            if e < 0.02 or self.t_phase > 30:
                self._next()
        elif self.phase == 4:  # across, above the target bin
            a, e = self.move(eef, np.array([drop[0], drop[1], carry_z]), CLOSE)
            if e < 0.015 or self.t_phase > 80:
                self._next()
        elif self.phase == 5:  # down into it
            a, e = self.move(eef, drop, CLOSE)
            if e < 0.01 or self.t_phase > 30:
                self._next()
        elif self.phase == 6:  # let go
            a, _ = self.move(eef, drop, OPEN)
            if self.t_phase >= 8:
                self._next()
        else:  # move away: the success check needs the gripper clear of the can
            a, _ = self.move(eef, drop + [0, 0, 0.15], OPEN)
        return a


EXPERTS = {"lift": LiftExpert, "stack": StackExpert, "can-to-bin": CanToBinExpert}


def make_expert(task: str, env, seed: int, noise: float = 0.05) -> Expert:
    return EXPERTS[task](env, seed, noise)
