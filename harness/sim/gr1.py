"""The `gr1-tabletop` suite: the GR1 humanoid (arms only, Fourier hands) on robosuite 1.5.

The embedded stand-in for RoboCasa-GR1 (not on PyPI; see `harness.benchmarks.robocasa` for the
adapter used when it is installed). Same shape as `tabletop-mini`: tasks are data, `GR1Env`
runs one, `harness.sim.gr1_experts` demonstrates it. One ego camera on the robot's head.

Action (24) = [right arm OSC_POSE delta (6), left arm (6), right hand (6), left hand (6)], all in
[-1, 1]: arm deltas scale to 5 cm / 0.5 rad per step in the robot base frame (robosuite's BASIC
composite controller; GR1's default mink IK controller is missing from the wheel); hand values
drive the six actuated finger joints, -1 open, +1 closed.
State (36) = right/left hand site position (3) + quaternion xyzw (4), then the 11 finger joint
positions of each hand.
"""

from __future__ import annotations

import numpy as np

from harness.errors import ThawError
from harness.sim.env import SeededRobosuiteEnv
from harness.sim.tasks import TaskSpec, suite_lookups

SUITE = "gr1-tabletop"
ROBOT = "GR1ArmsOnly"
CONTROL_HZ = 20
VIEW_CAMERAS = {"ego": "robot0_robotview"}  # a head-mounted camera looking down at the table
VIEWS = tuple(VIEW_CAMERAS)
_ARM = ("dx", "dy", "dz", "droll", "dpitch", "dyaw")
_HAND = ("thumb_yaw", "thumb_bend", "index", "middle", "ring", "pinky")
ACTION_NAMES = tuple(f"{s}_{n}" for s in ("right", "left") for n in _ARM) + tuple(
    f"{s}_hand_{n}" for s in ("right", "left") for n in _HAND)
STATE_NAMES = tuple(f"{s}_eef_{n}" for s in ("right", "left") for n in ("x", "y", "z", "qx", "qy", "qz", "qw")) + tuple(
    f"{s}_finger_q{i}" for s in ("right", "left") for i in range(11))
STATE_DIM, ACTION_DIM = len(STATE_NAMES), len(ACTION_NAMES)
# action slices, for experts and tests
RIGHT_ARM, LEFT_ARM, RIGHT_HAND, LEFT_HAND = slice(0, 6), slice(6, 12), slice(12, 18), slice(18, 24)

TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec(
            "pick-cube-right",
            "GR1Lift",
            1,
            ("pick up the red cube with your right hand", "lift the red block with the right hand",
             "grab the cube on the right and raise it"),
            max_steps=160,
            env_kwargs={"side": "right"},
        ),
        TaskSpec(
            "pick-cube-left",
            "GR1Lift",
            1,
            ("pick up the red cube with your left hand", "lift the red block with the left hand",
             "grab the cube on the left and raise it"),
            max_steps=160,
            env_kwargs={"side": "left"},
        ),
        TaskSpec(
            "stack-cube",
            "GR1Stack",
            2,
            ("stack the red cube on the green cube", "put the red block on top of the green block",
             "place the red cube onto the green one"),
            max_steps=300,
        ),
    )
}


get_task, resolve_tasks, check_views = suite_lookups(SUITE, TASKS, VIEW_CAMERAS)


class GR1Env(SeededRobosuiteEnv):
    """reset(seed) / step(action) / close() over one GR1 task; the same interface as TabletopEnv."""

    benchmark = SUITE

    def __init__(self, task: str, image_size: int = 64, views: tuple[str, ...] = VIEWS, cameras: bool = True,
                 max_steps: int | None = None):
        spec = get_task(task)
        check_views(views)
        import harness.sim.gr1_envs  # noqa: F401  (registers GR1Lift/GR1Stack with robosuite)

        self._build(spec, views, cameras, image_size, max_steps, robot=ROBOT, view_cameras=VIEW_CAMERAS,
                    control_hz=CONTROL_HZ, action_dim=ACTION_DIM, no_camera="frontview")
        if self.robosuite.action_dim != ACTION_DIM:  # a robosuite upgrade that changes GR1 must fail loudly
            raise ThawError(f"{ROBOT} takes {self.robosuite.action_dim}-dim actions; {SUITE} expects {ACTION_DIM}")

    def _state(self) -> np.ndarray:
        o = self.raw_obs
        return np.concatenate([o["robot0_right_eef_pos"], o["robot0_right_eef_quat"], o["robot0_left_eef_pos"],
                               o["robot0_left_eef_quat"], o["robot0_right_gripper_qpos"], o["robot0_left_gripper_qpos"]])
