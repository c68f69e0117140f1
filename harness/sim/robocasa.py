"""RoboCasa-GR1 tabletop (the paper's GR1 benchmark), used when `robocasa` is importable.

RoboCasa is not on PyPI and needs its own robosuite fork, so like LIBERO it runs in its own
environment as a client of `thaw serve`; this module is the registry both sides share (pure
standard library) plus the check that says what to install. The 24 environments are the GR00T
RoboCasa-GR1 tabletop set (6 articulated-receptacle pick-and-place + 18 novel-object
"Posttrain" splits), evaluated 20 episodes each in the paper. Embodiment: GR1 arms + waist with
Fourier hands; action 29-D = left arm 7, right arm 7, left hand 6, right hand 6, waist 3 (joint
targets); state 58-D = the same 29 joint positions as sin and cos (the benchmark's proprio layout).
"""

from __future__ import annotations

import difflib
import importlib.util

from harness.errors import ThawError

BENCHMARK = "robocasa-gr1"
EPISODES_PER_TASK = 20
ENV_PREFIX, ENV_SUFFIX = "gr1_unified/", "_GR1ArmsAndWaistFourierHands_Env"
ACTION_PARTS = (("left_arm", 7), ("right_arm", 7), ("left_hand", 6), ("right_hand", 6), ("waist", 3))
ACTION_DIM = sum(n for _, n in ACTION_PARTS)  # 29
STATE_DIM = 2 * ACTION_DIM  # 58
VIEWS = ("ego",)
_RECEPTACLES = ("PnPBottleToCabinetClose", "PnPCanToDrawerClose", "PnPCupToDrawerClose", "PnPMilkToMicrowaveClose",
                "PnPPotatoToMicrowaveClose", "PnPWineToCabinetClose")
_NOVEL = {
    "Cuttingboard": ("Basket", "Cardboardbox", "Pan", "Pot", "Tieredbasket"),
    "Placemat": ("Basket", "Bowl", "Plate", "Tieredshelf"),
    "Plate": ("Bowl", "Cardboardbox", "Pan", "Plate"),
    "Tray": ("Cardboardbox", "Plate", "Pot", "Tieredbasket", "Tieredshelf"),
}
TASKS: tuple[str, ...] = _RECEPTACLES + tuple(
    f"PosttrainPnPNovelFrom{src}To{dst}SplitA" for src, dsts in _NOVEL.items() for dst in dsts)


def env_id(task: str) -> str:
    """The gym id RoboCasa registers for a task."""
    return f"{ENV_PREFIX}{get_task(task)}{ENV_SUFFIX}"


def get_task(name: str) -> str:
    if name not in TASKS:
        near = difflib.get_close_matches(name, TASKS, n=1)
        hint = f" (did you mean '{near[0]}'?)" if near else ""
        raise ThawError(f"unknown RoboCasa-GR1 task '{name}'{hint}; {len(TASKS)} valid tasks, e.g. {TASKS[0]}")
    return name


def available() -> bool:
    return importlib.util.find_spec("robocasa") is not None


def require() -> None:
    """Fail in one line, saying what to do, when RoboCasa is not installed here."""
    if not available():
        raise ThawError("robocasa is not importable in this Python: RoboCasa is not on PyPI; install it (and its "
                        "robosuite fork) from source in its own environment and run its client against `thaw serve`; "
                        "the embedded stand-in is data.benchmark=gr1-tabletop")
