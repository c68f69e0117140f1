"""The LIBERO evaluation as data: suites, step limits, episodes, views, state and action layout.

Pure standard library: it is imported both by the harness (configs, presets, tests) and by the
client inside LIBERO's own environment. Step limits are the values openpi, OpenVLA and StarVLA
evaluate with (about the longest demonstration of each suite plus margin; LIBERO itself defines
none). Task names are LIBERO's, in its benchmark order; the client still takes tasks and init
states from LIBERO's registry at run time, and `tests/test_libero.py` checks names, counts and
init states against it.
"""

from __future__ import annotations

from dataclasses import dataclass

from harness.errors import ThawError, did_you_mean

BENCHMARK = "libero"
EPISODES_PER_TASK = 50  # the paper: 4 suites x 10 tasks x 50 episodes, from LIBERO's fixed init states
TASKS_PER_SUITE = 10
SETTLE_STEPS = 10  # no-op steps after set_init_state while objects fall into place (not counted)
CONTROL_HZ = 20
REPLAN = 5  # actions executed per policy call: openpi's and StarVLA's LIBERO evaluation setting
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
    tasks: tuple[str, ...]  # LIBERO's task names, in its benchmark order (task index = position)

    @property
    def n_tasks(self) -> int:
        return len(self.tasks)

    def task_index(self, task: str | int) -> int:
        """A task given by its index in the suite or by its LIBERO name."""
        if isinstance(task, int) or str(task).isdigit():
            i = int(task)
            if not 0 <= i < self.n_tasks:
                raise ThawError(f"task index {i} is out of range for {self.name}: 0..{self.n_tasks - 1}")
            return i
        if task not in self.tasks:
            hint = did_you_mean(task, self.tasks)
            raise ThawError(f"'{task}' is not a task of {self.name}{hint}; give an index 0..{self.n_tasks - 1} or a name")
        return self.tasks.index(task)


_PLATE = "_and_place_it_on_the_plate"
_BASKET = "_and_place_it_in_the_basket"
SUITES: dict[str, LiberoSuite] = {
    s.name: s
    for s in (
        LiberoSuite("libero_spatial", 220, tuple(f"pick_up_the_black_bowl_{where}{_PLATE}" for where in (
            "between_the_plate_and_the_ramekin", "next_to_the_ramekin", "from_table_center", "on_the_cookie_box",
            "in_the_top_drawer_of_the_wooden_cabinet", "on_the_ramekin", "next_to_the_cookie_box", "on_the_stove",
            "next_to_the_plate", "on_the_wooden_cabinet"))),
        LiberoSuite("libero_object", 280, tuple(f"pick_up_the_{what}{_BASKET}" for what in (
            "alphabet_soup", "cream_cheese", "salad_dressing", "bbq_sauce", "ketchup", "tomato_sauce", "butter",
            "milk", "chocolate_pudding", "orange_juice"))),
        LiberoSuite("libero_goal", 300, (
            "open_the_middle_drawer_of_the_cabinet", "put_the_bowl_on_the_stove",
            "put_the_wine_bottle_on_top_of_the_cabinet", "open_the_top_drawer_and_put_the_bowl_inside",
            "put_the_bowl_on_top_of_the_cabinet", "push_the_plate_to_the_front_of_the_stove",
            "put_the_cream_cheese_in_the_bowl", "turn_on_the_stove", "put_the_bowl_on_the_plate",
            "put_the_wine_bottle_on_the_rack")),
        LiberoSuite("libero_10", 520, (
            "LIVING_ROOM_SCENE2_put_both_the_alphabet_soup_and_the_tomato_sauce_in_the_basket",
            "LIVING_ROOM_SCENE2_put_both_the_cream_cheese_box_and_the_butter_in_the_basket",
            "KITCHEN_SCENE3_turn_on_the_stove_and_put_the_moka_pot_on_it",
            "KITCHEN_SCENE4_put_the_black_bowl_in_the_bottom_drawer_of_the_cabinet_and_close_it",
            "LIVING_ROOM_SCENE5_put_the_white_mug_on_the_left_plate_and_put_the_yellow_and_white_mug_on_the_right_plate",
            "STUDY_SCENE1_pick_up_the_book_and_place_it_in_the_back_compartment_of_the_caddy",
            "LIVING_ROOM_SCENE6_put_the_white_mug_on_the_plate_and_put_the_chocolate_pudding_to_the_right_of_the_plate",
            "LIVING_ROOM_SCENE1_put_both_the_alphabet_soup_and_the_cream_cheese_box_in_the_basket",
            "KITCHEN_SCENE8_put_both_moka_pots_on_the_stove",
            "KITCHEN_SCENE6_put_the_yellow_and_white_mug_in_the_microwave_and_close_it")),
    )
}


def get_suite(name: str) -> LiberoSuite:
    if name not in SUITES:
        hint = did_you_mean(name, SUITES)
        raise ThawError(f"unknown LIBERO suite '{name}'{hint}; valid suites: {', '.join(SUITES)}")
    return SUITES[name]


def resolve_suites(names=()) -> list[LiberoSuite]:
    return [get_suite(n) for n in names] if names else list(SUITES.values())
