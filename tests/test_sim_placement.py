"""A task's narrowed initial-state spread (TaskSpec.placement, TaskSpec.regions) on real robosuite: its movable objects
land inside the narrowed ranges, fixed placements and narrower ranges keep theirs, and PickPlaceCan's
cleared objects need no room in it."""

import dataclasses

import numpy as np
import pytest

from harness.sim import TASKS
from harness.sim.env import TabletopEnv
from harness.sim.placement import narrow_placement

pytest.importorskip("robosuite")

# where robosuite centres each task's movable objects: the table's centre (Lift, Stack), bin 1's (PickPlaceCan)
CENTRES = {"lift": (0.0, 0.0), "stack": (0.0, 0.0), "can-to-bin": (0.1, -0.25)}
MOVABLE = {"lift": ("cube_pos",), "stack": ("cubeA_pos", "cubeB_pos"), "can-to-bin": ("Can_pos",)}


@pytest.mark.parametrize("task", [t for t, spec in TASKS.items() if spec.placement is not None])
def test_narrowed_tasks_place_their_objects_inside_the_narrowed_ranges(task):
    half = np.array(TASKS[task].placement)
    env = TabletopEnv(task, cameras=False)
    try:
        xy = []
        for seed in range(12):
            env.reset(seed)
            xy += [env.raw_obs[key][:2] - CENTRES[task] for key in MOVABLE[task]]
    finally:
        env.close()
    xy = np.abs(np.array(xy))
    assert (xy <= half + 1e-6).all(), xy.max(axis=0)
    assert (xy.max(axis=0) > half / 3).all()  # still a spread, not one scene


def test_narrowing_keeps_fixed_and_narrower_samplers_and_drops_cleared_objects(monkeypatch):
    # from robosuite's own placement: the task as it would be without a spec of its own
    monkeypatch.setitem(TASKS, "can-to-bin", dataclasses.replace(TASKS["can-to-bin"], placement=None))
    env = TabletopEnv("can-to-bin", cameras=False)
    try:
        samplers = env.robosuite.placement_initializer.samplers
        before = {name: (list(s.x_range), list(s.y_range)) for name, s in samplers.items()}
        (x0, y0) = before["CollisionObjectSampler"]
        assert len(samplers["CollisionObjectSampler"].mujoco_objects) == 4  # robosuite places all four
        assert narrow_placement(env.robosuite, (0.01, 0.5)) == 1
        movable = samplers["CollisionObjectSampler"]
        mid = sum(x0) / 2
        assert movable.x_range == pytest.approx([mid - 0.01, mid + 0.01])
        # 0.5 is wider than its own range: kept, less the can's radius its boundary check kept clear
        assert movable.y_range == pytest.approx([y0[0] + 0.025, y0[1] - 0.025])
        assert not movable.ensure_object_boundary_in_range  # the ranges now bound the can's centre
        assert [o.name for o in movable.mujoco_objects] == ["Can"]  # the three cleared objects left it
        for name, s in samplers.items():
            if name != "CollisionObjectSampler":  # the bins' target markers do not move
                assert (list(s.x_range), list(s.y_range)) == before[name]
        for seed in range(4):  # and it still places the can, now within 1 cm of bin 1's centre in x
            env.reset(seed)
            assert abs(env.raw_obs["Can_pos"][0] - CENTRES["can-to-bin"][0] - mid) <= 0.01 + 1e-6
    finally:
        env.close()


def test_stacks_cubes_start_in_their_own_regions_and_the_expert_still_stacks():
    from harness.data.collect import rollout

    regions = {name: (x, y, half) for name, x, y, half in TASKS["stack"].regions}
    env = TabletopEnv("stack", cameras=False)
    try:
        offsets = {"cubeA": [], "cubeB": []}
        for seed in range(12):
            env.reset(seed)
            for name, (x, y, _) in regions.items():
                offsets[name].append(env.raw_obs[f"{name}_pos"][:2] - np.array([x, y]))
        for name, (_, _, half) in regions.items():
            d = np.abs(np.array(offsets[name]))
            assert (d <= half + 1e-6).all(), (name, d.max(axis=0))
            assert (d.max(axis=0) > half / 3).all()  # a spread within the region, not one scene
        assert sum(rollout(env, seed, 0.05, record=False)[0] for seed in range(6)) == 6
    finally:
        env.close()


def test_a_region_for_an_object_the_task_lacks_is_refused_naming_the_objects():
    from harness.sim.placement import place_in_regions

    env = TabletopEnv("lift", cameras=False)
    try:
        with pytest.raises(ValueError, match="no movable object 'cubeZ' in Lift; objects: cube"):
            place_in_regions(env.robosuite, (("cubeZ", 0.0, 0.0, 0.01),))
    finally:
        env.close()
