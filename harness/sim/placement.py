"""Narrow a robosuite task's object placement: the initial-state spread of a `TaskSpec.placement`.

robosuite draws each movable object's position from a uniform sampler about a reference point
(Lift +-3 cm, Stack +-8 cm, PickPlaceCan anywhere in its bin); fixed placements (PickPlace's
visual targets) are samplers with an empty range. Narrowing rewrites the ranges of the movable
ones in place, before the first reset, so every reset (and the seeding of env.rng) is unchanged
but for where the objects can land. A half-range bounds the objects' centres.
"""

from __future__ import annotations


def _samplers(initializer):
    """The uniform samplers under a (possibly composite) placement initializer."""
    children = getattr(initializer, "samplers", None)
    if children is None:
        return [initializer]
    return [leaf for child in children.values() for leaf in _samplers(child)]


def _cleared_objects(env) -> set[str]:
    """Objects a single-object PickPlace (mode 2: one fixed object, PickPlaceCan's) moves out of the
    scene right after placing them: they need no room in the narrowed range, and would not fit."""
    if getattr(env, "single_object_mode", 0) != 2:
        return set()
    return {obj.name for i, obj in enumerate(env.objects) if i != env.object_id}


def place_in_regions(env, regions: tuple[tuple[str, float, float, float], ...]) -> None:
    """Give each named object of robosuite `env` a square of its own, as LIBERO's task files give
    every object its own initial region: (object, x, y, half-width), x and y about the sampler's
    reference point. The one sampler robosuite draws them all from (Stack: both cubes anywhere in
    +-8 cm) becomes one per object, drawn in the order given, on the same generator (env.rng), with
    the same turn, height and collision check."""
    from robosuite.utils.placement_samplers import SequentialCompositeSampler, UniformRandomSampler

    shared = env.placement_initializer
    objects = {o.name: o for o in shared.mujoco_objects}
    missing = [name for name, *_ in regions if name not in objects]
    if missing:
        raise ValueError(f"no movable object '{missing[0]}' in {type(env).__name__}; objects: {', '.join(objects)}")
    composite = SequentialCompositeSampler(name=shared.name)
    for name, x, y, half in regions:
        composite.append_sampler(UniformRandomSampler(
            name=f"{name}Region", mujoco_objects=objects[name], x_range=[x - half, x + half],
            y_range=[y - half, y + half], rotation=shared.rotation, rotation_axis=shared.rotation_axis,
            ensure_object_boundary_in_range=False, ensure_valid_placement=True, reference_pos=shared.reference_pos,
            z_offset=shared.z_offset, rng=env.rng))
    env.placement_initializer = composite


def narrow_placement(env, half_ranges: tuple[float, float]) -> int:
    """Place the objects' centres of robosuite `env`'s movable samplers within +-half_ranges of their
    range's centre, a range already narrower keeping its own width. A sampler that kept whole objects
    inside its range (PickPlace's bin: centres within the range less the object's radius) has that
    margin taken off its cap and its check turned off, so the half-range is where the centres land.
    Returns how many samplers it changed."""
    changed, cleared = 0, _cleared_objects(env)
    for sampler in _samplers(env.placement_initializer):
        if cleared:
            sampler.mujoco_objects = [o for o in sampler.mujoco_objects if o.name not in cleared]
        ranges = (getattr(sampler, "x_range", None), getattr(sampler, "y_range", None))
        if any(r is None for r in ranges) or all(r[0] == r[1] for r in ranges):
            continue  # a fixed placement (a target marker): not an initial-state spread
        margin = 0.0
        if sampler.ensure_object_boundary_in_range:
            margin = max((o.horizontal_radius for o in sampler.mujoco_objects), default=0.0)
            sampler.ensure_object_boundary_in_range = False
        for axis, (low, high), half in zip("xy", ranges, half_ranges, strict=True):
            centre, width = (low + high) / 2, min(half, (high - low) / 2 - margin)
            setattr(sampler, f"{axis}_range", [centre - width, centre + width])
        changed += 1
    return changed
