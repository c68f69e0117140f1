"""The LIBERO evaluation as data: suites, step limits, episodes, views, state and action layout.

Pure standard library: it is imported both by the harness (configs, presets, tests) and by the
client inside LIBERO's own environment. Step limits are the usual openpi/StarVLA values (about
the longest demonstration of each suite plus margin); tasks and init states come from LIBERO's
own benchmark registry at run time, and `tests/test_libero.py` checks these against it.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

from harness.errors import ThawError

BENCHMARK = "libero"
EPISODES_PER_TASK = 50  # the paper: 4 suites x 10 tasks x 50 episodes, from LIBERO's fixed init states
TASKS_PER_SUITE = 10
SETTLE_STEPS = 10  # no-op steps after set_init_state while objects fall into place (not counted)
CONTROL_HZ = 20
# model view -> LIBERO observation key; both are rendered upside down and flipped by the client
VIEW_KEYS = {"agentview": "agentview_image", "wrist": "robot0_eye_in_hand_image"}
VIEWS = tuple(VIEW_KEYS)
# state = eef position (3) + eef orientation as axis-angle (3) + the two gripper finger joints (2)
STATE_NAMES = ("eef_x", "eef_y", "eef_z", "eef_ax", "eef_ay", "eef_az", "finger_left", "finger_right")
# action = OSC_POSE deltas (6) + gripper (-1 open, +1 close), LIBERO's own controller
ACTION_NAMES = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper")
STATE_DIM, ACTION_DIM = len(STATE_NAMES), len(ACTION_NAMES)
NOOP_ACTION = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0)


@dataclass(frozen=True)
class LiberoSuite:
    name: str
    max_steps: int  # control steps per episode after settling
    n_tasks: int = TASKS_PER_SUITE


SUITES: dict[str, LiberoSuite] = {
    s.name: s
    for s in (
        LiberoSuite("libero_spatial", 220),
        LiberoSuite("libero_object", 280),
        LiberoSuite("libero_goal", 300),
        LiberoSuite("libero_10", 520),
    )
}


def get_suite(name: str) -> LiberoSuite:
    if name not in SUITES:
        near = difflib.get_close_matches(name, SUITES, n=1)
        hint = f" (did you mean '{near[0]}'?)" if near else ""
        raise ThawError(f"unknown LIBERO suite '{name}'{hint}; valid suites: {', '.join(SUITES)}")
    return SUITES[name]


def resolve_suites(names=()) -> list[LiberoSuite]:
    return [get_suite(n) for n in names] if names else list(SUITES.values())
