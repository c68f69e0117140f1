"""Fast-WAM adapter, the harness world model and its control, and the cache build (shards, resume, CLI)."""

import numpy as np
import pytest
import torch

from harness.cache import FeatureCache, merge_caches
from harness.cli import main
from harness.errors import ThawError
from harness.teachers.extract import build_cache
from harness.teachers.synthetic import moving_square_episodes, samples, transitions
from harness.teachers.world_model import (
    FrameModel,
    WorldModelConfig,
    WorldModelTeacher,
    save_world_model,
    train_world_model,
)

VIEWS = ("agentview", "wrist")


@pytest.fixture(scope="module")
def episodes():
    return moving_square_episodes(episodes=10, length=20)


def test_fast_wam_frame0_tokens_at_the_middle_block(tmp_path):
    pytest.importorskip("diffusers")
    from harness.teachers.fast_wam import FastWAMTeacher
    from harness.teachers.tiny import save_tiny_teacher

    save_tiny_teacher("fast-wam", tmp_path / "fw")
    teacher = FastWAMTeacher.from_pretrained(tmp_path / "fw", layer=2)
    images = torch.randint(0, 256, (2, 2, 64, 64, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    feats = teacher.features({"images": images})
    assert feats.shape == (2, 2, 32) and torch.equal(feats, teacher.features({"images": images}))
    # by hand: the output of block 2 (index 1) over the 8x8 latent frame-0 tokens, one view at a time
    got = []
    hook = teacher.transformer.blocks[1].register_forward_hook(lambda m, a, o: got.append(o))
    z = teacher.latents(images[:, 1])
    teacher.transformer(hidden_states=z, timestep=torch.zeros(2, dtype=torch.long),
                        encoder_hidden_states=torch.zeros(2, 1, 16))
    hook.remove()
    assert got[0].shape[1] == 64
    torch.testing.assert_close(feats[:, 1], got[0].mean(1), rtol=1e-5, atol=1e-6)
    with pytest.raises(ThawError, match="out of range: this DiT has 4 blocks"):
        FastWAMTeacher.from_pretrained(tmp_path / "fw", layer=15)


@pytest.mark.slow  # ~15 s unloaded, minutes on a busy 2-core box
def test_world_model_beats_copy_the_present_on_heldout_episodes(episodes):
    cfg = WorldModelConfig(horizon=2, action_steps=2)
    _, metrics = train_world_model(transitions(episodes, 2, 2), cfg, steps=100, lr=3e-3)
    print(f"held-out future MSE {metrics['heldout_future_mse']:.5f} vs copy-the-present {metrics['heldout_copy_present']:.5f}")
    assert metrics["heldout_future_mse"] < 0.9 * metrics["heldout_copy_present"]


def test_warp_is_the_identity_at_zero_flow_and_moves_pixels_by_the_flow():
    model = FrameModel(WorldModelConfig(horizon=2, action_steps=2))
    frames = torch.randint(0, 256, (2, 2, 64, 64, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    now = model.small(frames)
    # a fresh world model's flow and residual are zero: it starts exactly at copying the present frame
    torch.testing.assert_close(model(frames, torch.randn(2, 2, 7)), now)
    flow = torch.zeros(4, 2, 32, 32)
    flow[:, 0] = 2 / 32  # one pixel to the right, in half-widths: each pixel reads its right neighbour
    moved = FrameModel.warped(now, flow).view(now.shape)
    torch.testing.assert_close(moved[..., :-1], now[..., 1:])
    flow[:, 0], flow[:, 1] = 0, -2 / 32  # one pixel up: each row reads the row above it
    moved = FrameModel.warped(now, flow).view(now.shape)
    torch.testing.assert_close(moved[..., 1:, :], now[..., :-1, :])


def test_a_teacher_saved_before_the_warp_loads_as_residual_only(tmp_path):
    import json

    old = FrameModel(WorldModelConfig(horizon=2, action_steps=2, warp=False))
    folder = save_world_model(old, tmp_path / "wm")
    saved = json.loads((folder / "teacher.json").read_text())
    del saved["config"]["warp"]  # what a teacher of an earlier harness wrote
    (folder / "teacher.json").write_text(json.dumps(saved))
    from harness import integrity
    from harness.teachers.world_model import load_world_model

    integrity.record(folder, [folder / "model.safetensors", folder / "teacher.json"])
    assert load_world_model(folder).cfg.warp is False


def test_control_teacher_same_size_and_never_reads_the_future(episodes):
    tr = transitions(episodes, 2, 2)
    scrambled = transitions(episodes, 2, 2)
    scrambled.future = np.random.default_rng(0).integers(0, 256, tr.future.shape, dtype=np.uint8)
    control = WorldModelConfig(horizon=0, action_steps=2)
    a, _ = train_world_model(tr, control, steps=5)
    b, _ = train_world_model(scrambled, control, steps=5)
    for (name, p), q in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.equal(p, q), name  # identical weights: the future frames were never used
    world = FrameModel(WorldModelConfig(horizon=2, action_steps=2))
    assert sum(p.numel() for p in a.parameters()) == sum(p.numel() for p in world.parameters())


@pytest.fixture(scope="module")
def wm_teacher(tmp_path_factory):
    torch.manual_seed(0)
    folder = save_world_model(FrameModel(WorldModelConfig(horizon=2, action_steps=2)), tmp_path_factory.mktemp("wm") / "wm")
    return WorldModelTeacher.from_pretrained(folder)


class _Killed(Exception):
    pass


def test_shards_merged_and_killed_build_resumed_equal_one_pass(tmp_path, episodes, wm_teacher):
    data = samples(episodes)  # 200 frames
    kw = dict(dataset="synthetic", dataset_version="1", batch_size=16, chunk_size=48, progress=False)
    one = build_cache(tmp_path / "one", wm_teacher, data, VIEWS, **kw)
    shards = [build_cache(tmp_path / "two", wm_teacher, data, VIEWS, shard=(i, 2), **kw) for i in (1, 0)]
    merge_caches(shards, tmp_path / "two")
    for name in ("features.bin", "index.npy", "meta.json"):
        assert (one / name).read_bytes() == (tmp_path / "two" / name).read_bytes()

    class Dying:  # the teacher process is killed during its 7th batch
        info, calls = wm_teacher.info, 0

        def features(self, batch):
            Dying.calls += 1
            if Dying.calls == 7:
                raise _Killed
            return wm_teacher.features(batch)

    with pytest.raises(_Killed):
        build_cache(tmp_path / "resumed", Dying(), data, VIEWS, **kw)
    with pytest.raises(ThawError, match="not a finished feature cache"):
        FeatureCache.open(tmp_path / "resumed")
    build_cache(tmp_path / "resumed", wm_teacher, data, VIEWS, **kw)
    for name in ("features.bin", "index.npy", "meta.json"):
        assert (one / name).read_bytes() == (tmp_path / "resumed" / name).read_bytes()
    cache = FeatureCache.open(one)
    want = wm_teacher.features({"images": torch.from_numpy(np.stack([data[37]["images"]]))}).numpy()
    np.testing.assert_allclose(cache.lookup([data[37]["trajectory_id"]], [37 % 20]), want, rtol=1e-3, atol=1e-3)
    assert cache.fingerprint["teacher"] == "thaw-wm" and cache.teacher_dim == 64


def test_cache_cli_info_verify_and_one_line_errors(tmp_path, episodes, wm_teacher, capsys):
    build_cache(tmp_path / "c", wm_teacher, samples(episodes), VIEWS, dataset="synthetic", dataset_version="1",
                progress=False)
    assert main(["cache", "info", str(tmp_path / "c")]) == 0
    assert "200 rows x 2 views" in capsys.readouterr().out
    assert main(["cache", "verify", str(tmp_path / "c"), "--expect", "teacher=thaw-wm"]) == 0
    assert main(["cache", "verify", str(tmp_path / "c"), "--expect", "layer=24"]) == 2
    err = capsys.readouterr().err
    assert "layer='latent', but this run asks for layer=24" in err and err.count("\n") == 1
    assert main(["cache", "info", str(tmp_path / "nothing")]) == 2


def test_every_key_finds_its_own_frame_with_margin(tmp_path, episodes, wm_teacher):
    """Every frame made unlike its neighbours, so a row read one key off (the previous or next
    frame, or another trajectory's) is far from the right one, not 1e-3 away from it."""
    rng = np.random.default_rng(4)
    data = samples(episodes)
    for s in data:
        s["images"] = rng.integers(0, 256, s["images"].shape, dtype=np.uint8)
    cache = FeatureCache.open(build_cache(tmp_path / "c", wm_teacher, data, VIEWS, dataset="synthetic",
                                          dataset_version="noise", progress=False))
    want = torch.cat([wm_teacher.features({"images": torch.from_numpy(np.stack([s["images"] for s in data[i:i + 25]]))})
                      for i in range(0, len(data), 25)]).numpy().astype(np.float64)
    traj = np.array([s["trajectory_id"] for s in data])
    base = np.array([s["base_index"] for s in data])
    order = rng.permutation(len(data))  # looked up out of order, as a shuffled batch does
    got = np.empty_like(want)
    got[order] = cache.lookup(traj[order], base[order]).astype(np.float64)
    err = np.linalg.norm((got - want).reshape(len(data), -1), axis=1)
    flat = want.reshape(len(data), -1)
    gaps = np.linalg.norm(flat[:, None] - flat[None], axis=-1) + np.diag(np.full(len(data), np.inf))
    nearest = gaps.min(axis=1)  # the closest other frame's features: what any wrong row would be at best
    print(f"largest lookup error {err.max():.2e}; smallest distance to another frame's row {nearest.min():.2e}")
    assert err.max() < 0.05 * nearest.min()


def test_a_finished_cache_of_another_dataset_is_refused_and_leftovers_go(tmp_path, episodes, wm_teacher):
    """A build onto a finished cache of another dataset is refused (never reported as built); the
    same build again does nothing; a killed commit's .old-/.tmp- folders are removed by the next one;
    a damaged staging chunk or build spec is one line naming the file."""
    kw = dict(batch_size=16, progress=False)
    data = samples(episodes)
    built = build_cache(tmp_path / "c", wm_teacher, data, VIEWS, dataset="a", dataset_version="1", **kw)
    before = (built / "meta.json").read_bytes()
    with pytest.raises(ThawError, match=r"already holds a finished cache built with dataset='a', this build has "
                                        r"dataset='b'"):
        build_cache(tmp_path / "c", wm_teacher, data, VIEWS, dataset="b", dataset_version="1", **kw)
    import copy
    import dataclasses

    other = copy.copy(wm_teacher)
    other.info = dataclasses.replace(wm_teacher.info, name="thaw-control")
    # the teacher is named, not the code_version that differs with it and sorts first
    with pytest.raises(ThawError, match=r"built with teacher='thaw-wm', this build has teacher='thaw-control'"):
        build_cache(tmp_path / "c", other, data, VIEWS, dataset="a", dataset_version="1", **kw)
    assert build_cache(tmp_path / "c", wm_teacher, data, VIEWS, dataset="a", dataset_version="1", **kw) == built
    assert (built / "meta.json").read_bytes() == before

    (tmp_path / ".d.old-12345678").mkdir()  # a commit killed between its two renames
    (tmp_path / ".d.tmp-12345678").mkdir()
    build_cache(tmp_path / "d", wm_teacher, data, VIEWS, dataset="a", dataset_version="1", **kw)
    assert not list(tmp_path.glob(".d.old-*")) and not list(tmp_path.glob(".d.tmp-*"))

    class Dying:  # killed after its first chunks are staged
        info, calls = wm_teacher.info, 0

        def features(self, batch):
            Dying.calls += 1
            if Dying.calls == 5:
                raise _Killed
            return wm_teacher.features(batch)

    with pytest.raises(_Killed):
        build_cache(tmp_path / "e", Dying(), data, VIEWS, dataset="a", dataset_version="1", chunk_size=32, **kw)
    chunk = sorted((tmp_path / "e").rglob("chunk-*.npz"))[0]
    chunk.write_bytes(chunk.read_bytes()[:100])
    with pytest.raises(ThawError, match=r"staged cache chunk '.*chunk-.*\.npz' is damaged") as err:
        build_cache(tmp_path / "e", wm_teacher, data, VIEWS, dataset="a", dataset_version="1", chunk_size=32, **kw)
    assert "\n" not in str(err.value)
    (tmp_path / "e" / "building.json").write_text('{"fingerprint": ')
    with pytest.raises(ThawError, match=r"building\.json' is not valid JSON"):
        build_cache(tmp_path / "e", wm_teacher, data, VIEWS, dataset="a", dataset_version="1", chunk_size=32, **kw)
