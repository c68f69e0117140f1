"""The `tabletop-mini` suite: which robosuite env each task is, its instructions and step limit.

A task is data (`TaskSpec`); `harness.sim.env.TabletopEnv` turns one into a running env and
`harness.sim.experts` holds the scripted demonstrator for each. Adding a task is one entry here
plus one expert.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from harness.errors import ThawError, did_you_mean

SUITE = "tabletop-mini"
CONTROL_HZ = 20
# Model view name -> robosuite camera. "wrist" is the eye-in-hand camera on the Panda hand.
VIEW_CAMERAS = {"agentview": "agentview", "wrist": "robot0_eye_in_hand"}
VIEWS = tuple(VIEW_CAMERAS)
# state = end-effector position (3) + quaternion xyzw (4) + the two finger joint positions (2)
STATE_NAMES = ("eef_x", "eef_y", "eef_z", "eef_qx", "eef_qy", "eef_qz", "eef_qw", "finger_left", "finger_right")
# action = OSC_POSE deltas in the robot base frame (scaled to 5 cm / 0.5 rad per step) + gripper
ACTION_NAMES = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper")
STATE_DIM, ACTION_DIM = len(STATE_NAMES), len(ACTION_NAMES)


@dataclass(frozen=True)
class TaskSpec:
    name: str
    env_name: str  # robosuite environment class
    difficulty: int  # 1 easiest; used only for ordering and reports
    instructions: tuple[str, ...]  # several phrasings; a seeded reset picks one
    max_steps: int  # step limit at CONTROL_HZ; about twice the expert's mean length
    env_kwargs: dict = field(default_factory=dict)
    # the robosuite observation key of the position of the object the task moves ("" = none named):
    # a play corpus records it, so a probe can ask what a teacher's features know of where it goes
    moved_object: str = ""
    # half-widths (m) of the x and y ranges the task's movable objects are placed in, about their
    # robosuite reference point (None: robosuite's own). LIBERO's initial states differ by a few cm;
    # robosuite's Stack (+-8 cm) and PickPlaceCan (the whole bin) spread theirs far wider than a few
    # dozen demonstrations of a small student cover (docs/miniature.md)
    placement: tuple[float, float] | None = None
    # each movable object its own initial square instead, as LIBERO's task files give them:
    # (robosuite object name, x, y, half-width) in m about the placement's reference point
    regions: tuple[tuple[str, float, float, float], ...] = ()


TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec(
            "lift",
            "Lift",
            1,
            ("pick up the red cube", "lift the red block off the table", "grab the cube and raise it"),
            max_steps=120,
            moved_object="cube_pos",
        ),
        TaskSpec(
            "stack",
            "Stack",
            2,
            (
                "stack the red cube on the green cube",
                "put the red block on top of the green block",
                "place the red cube onto the green one",
            ),
            max_steps=240,
            moved_object="cubeA_pos",  # the red cube, carried onto the green one
            # the red cube on one side, the green on the other, each within +-2 cm: robosuite draws
            # both anywhere in +-8 cm, and no student here told them apart (docs/miniature.md)
            regions=(("cubeA", 0.0, -0.06, 0.02), ("cubeB", 0.0, 0.06, 0.02)),
        ),
        TaskSpec(
            "can-to-bin",
            "PickPlaceCan",
            3,
            (
                "put the can in its bin",
                "move the soda can into the matching bin",
                "pick up the can and drop it in the right bin",
            ),
            max_steps=360,
            moved_object="Can_pos",
            placement=(0.03, 0.03),  # about bin 1's centre, as Lift's cube; not anywhere in it (+-12 x 17 cm)
        ),
    )
}


def suite_lookups(suite: str, tasks: dict[str, TaskSpec], view_cameras: dict[str, str]):
    """A suite module's `get_task`, `resolve_tasks` and `check_views` (the interface
    harness.sim.registry reads), made once here for every suite."""

    def get_task(name: str) -> TaskSpec:
        if name not in tasks:
            hint = did_you_mean(name, tasks)
            raise ThawError(f"unknown task '{name}' in suite {suite}{hint}; valid tasks: {', '.join(tasks)}")
        return tasks[name]

    def resolve_tasks(names: tuple[str, ...] | list[str] = ()) -> list[TaskSpec]:
        """The named tasks (all of the suite when empty), validated, in the order given."""
        return [get_task(n) for n in names] if names else list(tasks.values())

    def check_views(views: tuple[str, ...] | list[str]) -> None:
        unknown = [v for v in views if v not in view_cameras]
        if unknown:
            raise ThawError(f"suite {suite} has no camera view '{unknown[0]}'; views: {', '.join(view_cameras)}")

    return get_task, resolve_tasks, check_views


get_task, resolve_tasks, check_views = suite_lookups(SUITE, TASKS, VIEW_CAMERAS)
