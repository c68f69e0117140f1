"""robosuite's robot-alone MjModel, compiled when something reads it instead of at every build.

Each robosuite env build compiles every robot's MJCF a second time on its own
(`RobotModel.set_mujoco_model`) and keeps the result as `robot_model.mujoco_model`, for robosuite's
whole-body IK. Nothing the harness builds reads it (the BASIC controllers don't), yet it costs
0.3-1.3 CPU s of a 2.3-3.6 s lift build and about 125 MB that live as long as the env
(docs/benchmarks.md). Here the robot's XML is taken at the same point of the build and compiled
on first read: a reader gets the very model robosuite would have compiled then, and the scene's
own compile is unchanged (same model bytes, same rollouts; tests/test_sim_suite.py).
"""

from __future__ import annotations

_PATCHED = False
ROBOSUITE_SET_MUJOCO_MODEL = None  # robosuite's own, for the test that compares the two


class _CompiledOnRead:
    """`robot_model.mujoco_model`: the MjModel set, or the XML taken at `set_mujoco_model` time
    compiled at the first read."""

    SLOT = "_thaw_mujoco_model"  # where each robot model keeps either

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        value = obj.__dict__.get(self.SLOT)
        if isinstance(value, str):  # the robot's XML when robosuite asked for its model
            import mujoco

            value = obj.__dict__[self.SLOT] = mujoco.MjModel.from_xml_string(value)
        return value

    def __set__(self, obj, value):
        obj.__dict__[self.SLOT] = value


def compile_robot_models_on_read() -> None:
    """Patch robosuite's RobotModel as above. Idempotent."""
    global _PATCHED, ROBOSUITE_SET_MUJOCO_MODEL
    if _PATCHED:
        return
    import xml.etree.ElementTree as ET

    from robosuite.models.robots.robot_model import RobotModel

    def set_mujoco_model(self, mujoco_model=None):
        # the XML as robosuite's own get_model() would compile it now (the tree changes later,
        # when the env merges the robot into its world)
        self.mujoco_model = mujoco_model if mujoco_model is not None else ET.tostring(self.root, encoding="unicode")

    ROBOSUITE_SET_MUJOCO_MODEL = RobotModel.set_mujoco_model
    RobotModel.mujoco_model = _CompiledOnRead()
    RobotModel.set_mujoco_model = set_mujoco_model
    _PATCHED = True
