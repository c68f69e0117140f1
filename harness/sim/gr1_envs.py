"""robosuite environments for the GR1 humanoid at a tabletop, reachable by its arms.

robosuite's own Lift/Stack place GR1 0.55 m behind the table centre with its base 0.95 m up:
with its elbows straight its hands stop about 10 cm above the table top (measured), so
nothing on the table can be grasped. These subclasses keep the robosuite task (objects,
rewards, success checks) and only change where the robot stands and where objects appear:
the base is lowered and moved 5 cm forward, and objects are sampled inside the region each
hand reaches with its grasp orientation (x in [-0.28, -0.12], |y| in [0.10, 0.32] for the hand).

Subclassing registers the class with robosuite, so `robosuite.make("GR1Lift", ...)` works.
"""

from __future__ import annotations

import numpy as np
from robosuite.environments.manipulation.lift import Lift
from robosuite.environments.manipulation.stack import Stack
from robosuite.utils.placement_samplers import SequentialCompositeSampler, UniformRandomSampler

# GR1ArmsOnly's fixed base: robosuite's default is (-0.55, 0, 0.95)
BASE_POS = (-0.5, 0.0, 0.8)
TABLE_TOP = 0.8  # robosuite's table_offset z for Lift/Stack


def _sampler(name: str, obj, centre: tuple[float, float], half: float, rng) -> UniformRandomSampler:
    return UniformRandomSampler(
        name=name,
        mujoco_objects=obj,
        x_range=[-half, half],
        y_range=[-half, half],
        rotation=(-0.3, 0.3),  # near the hand's grasp axis; the hand's grasp tolerates this much yaw
        ensure_object_boundary_in_range=False,
        ensure_valid_placement=True,
        reference_pos=np.array([centre[0], centre[1], TABLE_TOP]),
        z_offset=0.01,
        rng=rng,
    )


class _GR1Placement:
    """Mixin: move the robot after robosuite placed it (the merged model shares the element)."""

    def _place_robot(self) -> None:
        self.robots[0].robot_model.set_base_xpos(np.array(BASE_POS))


class GR1Lift(_GR1Placement, Lift):
    """Lift the cube; `side` says which hand's half of the table the cube appears on."""

    def __init__(self, *args, side: str = "right", **kwargs):
        self.side = side
        super().__init__(*args, **kwargs)

    def _load_model(self):
        super()._load_model()
        self._place_robot()
        y = -0.2 if self.side == "right" else 0.2
        self.placement_initializer = _sampler("cube", self.cube, (-0.19, y), 0.03, self.rng)


class GR1Stack(_GR1Placement, Stack):
    """Stack the red cube (right of the table) on the green cube (nearer the middle)."""

    def _load_model(self):
        super()._load_model()
        self._place_robot()
        sampler = SequentialCompositeSampler(name="cubes")
        sampler.append_sampler(_sampler("cubeA", self.cubeA, (-0.16, -0.26), 0.02, self.rng))
        sampler.append_sampler(_sampler("cubeB", self.cubeB, (-0.19, -0.12), 0.02, self.rng))
        self.placement_initializer = sampler
