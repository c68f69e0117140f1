"""RoboCasa-GR1 tabletop (the paper's GR1 benchmark), used when RoboCasa is importable.

RoboCasa needs its own robosuite fork and numpy 2, so like LIBERO it runs in its own environment
as a client of `thaw serve` (`harness.robocasa.client`); this module is the registry both sides
share (pure standard library) plus the check that says what to install. The 24 environments are
the GR00T RoboCasa-GR1 tabletop set (6 articulated-receptacle pick-and-place + 18 novel-object
"Posttrain" splits), evaluated 20 episodes each in the paper. Embodiment: GR1 arms + waist with
Fourier hands; action 29-D = left arm 7, right arm 7, left hand 6, right hand 6, waist 3 (absolute
joint targets); state 58-D = sin and cos of the same 29 joint positions (GR00T's sin-cos state
transform for this embodiment). Step limit and actions per policy call are StarVLA's evaluation
settings for this benchmark (720 and 12).
"""

from __future__ import annotations

import importlib.util

from harness.errors import ThawError, did_you_mean

BENCHMARK = "robocasa-gr1"
EPISODES_PER_TASK = 20
ENV_PREFIX, ENV_SUFFIX = "gr1_unified/", "_GR1ArmsAndWaistFourierHands_Env"
ACTION_PARTS = (("left_arm", 7), ("right_arm", 7), ("left_hand", 6), ("right_hand", 6), ("waist", 3))
ACTION_DIM = sum(n for _, n in ACTION_PARTS)  # 29
STATE_DIM = 2 * ACTION_DIM  # 58
VIEWS = ("ego",)
MAX_STEPS = 720  # control steps per episode (20 Hz)
REPLAN = 12  # actions executed per policy call
# RoboCasa-GR1 is packaged under either name: `robocasa` (the robocasa-gr1-tabletop-tasks source
# tree) or `robocasa_gr1` (PyPI's praxis-robocasa-gr1 repack); both register the same gym ids.
PACKAGES = ("robocasa", "robocasa_gr1")
# the observation keys of GR00T's wrapper for this embodiment (state: "state.<part>" per ACTION_PARTS)
VIDEO_KEY = "video.ego_view_bg_crop_pad_res256_freq20"
INSTRUCTION_KEY = "annotation.human.coarse_action"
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
        hint = did_you_mean(name, TASKS)
        raise ThawError(f"unknown RoboCasa-GR1 task '{name}'{hint}; {len(TASKS)} valid tasks, e.g. {TASKS[0]}")
    return name


def package() -> str | None:
    """The importable RoboCasa-GR1 package name here, or None."""
    return next((name for name in PACKAGES if importlib.util.find_spec(name) is not None), None)


def available() -> bool:
    return package() is not None


def require() -> None:
    """Fail in one line, saying what to do, when RoboCasa is not installed here."""
    if not available():
        raise ThawError("RoboCasa-GR1 is not importable in this Python: create its environment with "
                        "`thaw env robocasa-gr1` (or install robocasa-gr1-tabletop-tasks from source) and run "
                        "`python -m harness.robocasa.client` there against `thaw serve`; "
                        "the embedded stand-in is data.benchmark=gr1-tabletop")
