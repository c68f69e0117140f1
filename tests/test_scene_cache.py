"""The compiled-scene cache (harness.sim.scene_cache): a scene built before loads instead of
compiling, a changed asset or damaged entry compiles afresh, a cache that cannot be written costs
only the speed-up, and a robosuite scene loaded from it steps and draws bit for bit as compiled."""

import numpy as np
import pytest

from harness.errors import ThawError
from harness.sim import scene_cache

MESH = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def scene(mesh_path) -> str:
    return f"""<mujoco><asset><mesh name="tet" file="{mesh_path}" scale=".1 .1 .1"/></asset>
      <worldbody><body><freejoint/><geom type="mesh" mesh="tet"/></body>
      <geom type="plane" size="1 1 .1" pos="0 0 -.5"/></worldbody></mujoco>"""


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "scenes"
    monkeypatch.setenv("THAW_SCENE_CACHE", str(folder))
    compiles = []
    real = scene_cache._compile
    monkeypatch.setattr(scene_cache, "_COMPILED_HERE", set())
    monkeypatch.setattr(scene_cache, "_compile", lambda xml: compiles.append(xml) or real(xml))
    mesh = tmp_path / "tet.obj"
    mesh.write_text(MESH)
    return folder, compiles, mesh


def another_process():
    """What a process that has not built the scene yet sees: nothing compiled here."""
    scene_cache._COMPILED_HERE.clear()


def rollout(model, steps=50):
    import mujoco

    data = mujoco.MjData(model)
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return data.qpos.copy()


def test_a_scene_built_before_loads_instead_of_compiling_and_steps_alike(cache):
    folder, compiles, mesh = cache
    first = scene_cache.compiled(scene(mesh))
    another_process()
    second = scene_cache.compiled(scene(mesh))
    assert len(compiles) == 1 and len(list(folder.glob("*.mjb"))) == 1
    assert np.array_equal(rollout(first), rollout(second))
    assert np.array_equal(first.mesh_vert, second.mesh_vert)


def test_a_scene_this_process_compiled_is_compiled_again_not_loaded(cache, monkeypatch):
    # MuJoCo keeps the parsed assets of its compiles: a second compile beats reading the binary back
    folder, compiles, mesh = cache
    loads = []
    real = scene_cache._load
    monkeypatch.setattr(scene_cache, "_load", lambda path: loads.append(path) or real(path))
    scene_cache.compiled(scene(mesh))
    scene_cache.compiled(scene(mesh))
    assert len(compiles) == 2 and len(loads) == 1  # the first call's miss only
    another_process()
    scene_cache.compiled(scene(mesh))
    assert len(compiles) == 2 and len(loads) == 2


def test_an_edited_asset_or_another_xml_is_a_miss(cache):
    folder, compiles, mesh = cache
    import os

    import mujoco

    first = scene_cache.compiled(scene(mesh))
    mesh.write_text(MESH.replace("v 0 0 1", "v 0 0 2"))  # the binary embeds the mesh: a stale one must not load
    later = mesh.stat().st_mtime + 10  # MuJoCo keeps parsed assets by path and modification time
    os.utime(mesh, (later, later))
    edited = scene_cache.compiled(scene(mesh))
    assert len(compiles) == 2
    assert edited.body_mass[1] > 1.5 * first.body_mass[1]  # twice the volume
    assert np.array_equal(edited.body_mass, mujoco.MjModel.from_xml_string(scene(mesh)).body_mass)
    scene_cache.compiled(scene(mesh).replace('pos="0 0 -.5"', 'pos="0 0 -.6"'))
    assert len(compiles) == 3 and len(list(folder.glob("*.mjb"))) == 3


@pytest.mark.parametrize("damage", ["flip", "truncate", "empty"])
def test_a_damaged_entry_is_compiled_afresh_and_rewritten_never_loaded(cache, damage):
    folder, compiles, mesh = cache
    good = rollout(scene_cache.compiled(scene(mesh)))
    another_process()
    (entry,) = folder.glob("*.mjb")
    blob = bytearray(entry.read_bytes())
    if damage == "flip":
        blob[len(blob) // 2] ^= 0xFF  # in the model's numbers: would load, and simulate something else
    entry.write_bytes(bytes(blob[: len(blob) // 3]) if damage == "truncate" else b"" if damage == "empty" else bytes(blob))
    again = scene_cache.compiled(scene(mesh))
    assert len(compiles) == 2 and np.array_equal(rollout(again), good)
    entry.with_suffix(".sha256").unlink()  # a digest lost (a writer killed between its two files)
    another_process()
    scene_cache.compiled(scene(mesh))
    assert len(compiles) == 3
    assert scene_cache._load(entry) is not None  # rewritten whole


def test_switched_off_or_unwritable_or_unkeyable_compiles_and_still_gives_the_scene(cache, monkeypatch, tmp_path):
    folder, compiles, mesh = cache
    monkeypatch.setenv("THAW_SCENE_CACHE", "off")
    scene_cache.compiled(scene(mesh))
    scene_cache.compiled(scene(mesh))
    assert len(compiles) == 2 and not folder.exists()
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("THAW_SCENE_CACHE", str(blocker / "scenes"))  # its parent is a file: mkdir fails
    assert scene_cache.compiled(scene(mesh)).nmesh == 1
    monkeypatch.setenv("THAW_SCENE_CACHE", str(folder))
    assert scene_cache.key(scene("relative/tet.obj")) is None  # a file it cannot find: not keyed, not kept


def test_the_folder_keeps_under_its_limit_dropping_the_least_recently_loaded(cache, monkeypatch):
    import os

    folder, compiles, mesh = cache
    a = scene(mesh)
    b = a.replace('pos="0 0 -.5"', 'pos="0 0 -.6"')
    scene_cache.compiled(a)
    (entry_a,) = folder.glob("*.mjb")
    os.utime(entry_a, (1, 1))  # long unused
    size = entry_a.stat().st_size
    monkeypatch.setenv("THAW_SCENE_CACHE_MB", str(1.5 * size / 2**20))  # room for one entry
    scene_cache.compiled(b)
    assert sorted(p.name for p in folder.iterdir()) == [f"{scene_cache.key(b)}.mjb", f"{scene_cache.key(b)}.sha256"]
    stale = folder / "x.mjb12345.tmp"  # a writer killed before its rename
    stale.write_bytes(b"partial")
    os.utime(stale, (1, 1))
    another_process()
    scene_cache.compiled(a)
    assert not stale.exists()


def test_a_bad_size_limit_is_one_line_naming_the_variable(cache, monkeypatch):
    _, _, mesh = cache
    monkeypatch.setenv("THAW_SCENE_CACHE_MB", "lots")
    with pytest.raises(ThawError, match=r"THAW_SCENE_CACHE_MB='lots'.*a number >= 0"):
        scene_cache.compiled(scene(mesh))


def test_a_robosuite_scene_from_the_cache_steps_and_draws_as_the_compiled_one(tmp_path, monkeypatch):
    pytest.importorskip("robosuite")
    from harness.sim.env import TabletopEnv
    from harness.sim.registry import get_benchmark

    monkeypatch.setenv("THAW_SCENE_CACHE", str(tmp_path / "scenes"))
    monkeypatch.setattr(scene_cache, "_COMPILED_HERE", set())
    bench = get_benchmark("tabletop-mini")
    runs = []
    for _ in range(2):  # the first compiles and keeps the scene, the second (as another process) loads it
        another_process()
        env = TabletopEnv("lift", image_size=32)
        try:
            obs, _ = env.reset(3)
            expert = bench.make_expert("lift", env, 3)
            for _ in range(20):
                obs, *_ = env.step(expert.act(env.raw_obs))
            runs.append((env.robosuite.sim.data.qpos.copy(), {v: obs["images"][v].copy() for v in obs["images"]}))
        finally:
            env.close()
    assert len(list((tmp_path / "scenes").glob("*.mjb"))) == 1
    (q0, img0), (q1, img1) = runs
    assert np.array_equal(q0, q1)
    assert all(np.array_equal(img0[v], img1[v]) for v in img0)
