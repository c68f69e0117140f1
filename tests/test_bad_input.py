"""Bad input through the real CLI: exit 2, one line on stderr naming the key or file, nothing
written or changed. One row per class of mistake; a new verb adds its rows here.

Each row runs in its own folder holding copies of the artefacts it damages; the folder's whole
tree (names, sizes, modification times) must be the same after the command as before it.
"""

from __future__ import annotations

import json
import re
import shutil
import socket
import struct
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from eval_fixtures import save_tiny_policy

from harness.cli import main

NOT_UTF8 = b"name: caf\xe9\n"  # latin-1, as an editor set to another encoding saves it
# a file that differs from what its writer recorded (harness.integrity): refused before it is parsed
CHANGED = r"(is \d+ bytes, but \d+ were written|does not match the digest recorded|is missing, though)"


@dataclass
class Row:
    id: str
    argv: list[str]  # {dir}, {policy}, {run}, {dataset}, {world} are filled in per row
    expect: str  # a regex the error line must match: the key or file it names
    prepare: object = None  # function(dir, world) run before the command: copies and damage


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Healthy artefacts the rows copy: a policy folder, a LeRobot v3 dataset, a run with checkpoints."""
    from harness.data.episode import Episode
    from harness.data.lerobot_write import write_lerobot_v3

    root = tmp_path_factory.mktemp("world")
    save_tiny_policy(root / "policy")
    rng = np.random.default_rng(0)
    eps = [Episode(f"task {i}", rng.normal(size=(n, 9)).astype(np.float32), rng.uniform(-1, 1, (n, 7)).astype(np.float32),
                   {v: rng.integers(0, 256, (n, 16, 16, 3), dtype=np.uint8) for v in ("agentview", "wrist")})
           for i, n in enumerate((12, 10))]
    write_lerobot_v3(root / "dataset", eps, fps=20)
    assert main(["train", "--preset", "tiny", "--run-dir", str(root / "run"), f"data.dataset={root / 'dataset'}",
                 "train.steps=2", "train.checkpoint_every=1", "train.per_device_batch=2", "train.batch_size=2",
                 "track.wandb=disabled", "align.weight=0"]) == 0
    # teacher folders as `thaw teacher train` and `thaw teacher init` write them (with their digests)
    assert main(["teacher", "train", "--out", str(root / "wm"), "--dataset", str(root / "dataset"), "--steps", "1",
                 "--horizon", "2", "--batch-size", "4", "model.image_size=16"]) == 0
    for name, folder in (("cosmos3-nano", "tc"), ("vjepa2-ac", "tv"), ("fast-wam", "tf")):
        assert main(["teacher", "init", name, str(root / folder), "--image-size", "32"]) == 0
    return root


def _copy(name):
    def prepare(d, world):
        shutil.copytree(world / name, d / name)
    return prepare


def _damage(name, rel, how):
    """Copy artefact `name`, then damage its file `rel` (a glob): 'empty', 'truncate', 'garbage',
    'huge-header', 'not-utf8', 'delete'."""
    def prepare(d, world):
        shutil.copytree(world / name, d / name)
        (d / name / "done.json").unlink(missing_ok=True)  # a run killed after its last checkpoint resumes
        targets = sorted((d / name).glob(rel))
        assert targets, f"{name}/{rel} matched nothing"
        for path in targets:
            data = path.read_bytes()
            if how == "empty":
                path.write_bytes(b"")
            elif how == "truncate":
                path.write_bytes(data[: len(data) // 2])
            elif how == "garbage":
                path.write_bytes(b"\x00garbage, not what this file should hold" * 8)
            elif how == "huge-header":  # a safetensors header length far beyond the file
                path.write_bytes(struct.pack("<Q", 2**60) + data[8:])
            elif how == "not-utf8":
                path.write_bytes(NOT_UTF8)
            elif how == "delete":
                path.unlink()
            elif how == "flip":  # one byte of the data changed, the size kept: only a digest sees it
                at = len(data) * 3 // 4
                path.write_bytes(data[:at] + bytes([data[at] ^ 0x01]) + data[at + 1:])
    return prepare


def _rewritten(name, rel, change):
    """Copy artefact `name`, rewrite its file `rel` with `change(bytes) -> bytes` and record the new
    digest, as a writer would: what is refused is the value, not the file's integrity."""
    def prepare(d, world):
        from harness import integrity

        shutil.copytree(world / name, d / name)
        (d / name / "done.json").unlink(missing_ok=True)
        path = d / name / rel
        path.write_bytes(change(path.read_bytes()))
        integrity.record(path.parent, [path])
    return prepare


def _nan_head_weight(data: bytes) -> bytes:
    from safetensors.torch import load, save

    state = load(data)
    key = next(k for k in sorted(state) if k.startswith("head.") and state[k].is_floating_point())
    state[key] = state[key].clone()
    state[key].view(-1)[0] = float("nan")
    return save(state)


def _drop_a_head_tensor(data: bytes) -> bytes:
    from safetensors.torch import load, save

    state = load(data)
    del state[next(k for k in sorted(state) if k.startswith("head."))]
    return save(state)


def _misshape_a_head_tensor(data: bytes) -> bytes:
    from safetensors.torch import load, save

    state = load(data)
    key = next(k for k in sorted(state) if k.startswith("head.") and state[k].ndim == 2)
    state[key] = state[key][:, :-1].contiguous()
    return save(state)


def _nan_stats(data: bytes) -> bytes:
    import json

    stats = json.loads(data)
    stats["action"]["stats"]["mean"][0] = float("nan")
    return json.dumps(stats).encode()


def _forged_step(data: bytes) -> bytes:
    import json

    return json.dumps({**json.loads(data), "step": 1}).encode()


def _eval_missing_lines(d, world):
    from harness import results

    rows = [{"task": "lift", "suite": "tabletop-mini", "episode": i, "seed": i, "success": True, "steps": 3,
             "return": None, "wall_s": 0.1} for i in range(6)]
    results.write_run(d / "results", results.RunRecord("eval-x", "eval", config={}, tags={}))
    results.write_eval(d / "results", results.EvalRecord("eval-x", "ckpt-x", "tabletop-mini", 0, "local-a"), rows)
    path = d / "results" / "eval-x" / "episodes.jsonl"
    path.write_text("".join(path.read_text().splitlines(keepends=True)[:4]))


def _eval_record_edited(name: str, edit):
    """A finished evaluation in {dir}/results whose record file `name` was edited after it was written
    (a seed, a config key, the spec's episode count, a tag set): refused at the file, never tabulated."""
    def prepare(d, world):
        from harness import results

        rows = [{"task": "lift", "suite": "tabletop-mini", "episode": i, "seed": i, "success": True, "steps": 3,
                 "return": None, "wall_s": 0.1} for i in range(2)]
        results.write_run(d / "results", results.RunRecord("eval-x", "eval", config={"align": {"weight": 0.0}},
                                                            tags={"study": "main"}))
        results.write_spec(d / "results", "eval-x", {"tasks": ["lift"], "episodes_per_task": 2})
        results.write_eval(d / "results", results.EvalRecord("eval-x", "ckpt-x", "tabletop-mini", 0, "local-a"), rows)
        results.add_membership(d / "results" / "eval-x", {"study": "students"})
        [path] = (d / "results" / "eval-x").glob(name)
        data = json.loads(path.read_text())
        edit(data)
        path.write_text(json.dumps(data))
    return prepare


def _eval_spec_broken(complete: bool):
    """The folder `thaw eval {policy} --out {dir}/out` resumes (or finds finished), its eval_spec.json cut
    mid-way: the record is refused in one line, never resumed or reported against a guessed spec."""
    def prepare(d, world):
        from harness import results
        from harness.config import load_config
        from harness.eval.runner import evaluation_base_id

        shutil.copytree(world / "policy", d / "policy")
        cfg = load_config("tiny")
        run_id = evaluation_base_id(cfg, str(d / "policy"), cfg.eval.seeds[0], cfg.eval.device_slots[0])
        out = d / "out"
        rows = [{"task": "lift", "suite": "tabletop-mini", "episode": 0, "seed": 0, "success": True, "steps": 3,
                 "return": None, "wall_s": 0.1}]
        results.write_run(out, results.RunRecord(run_id, "eval", config={}, tags={}))
        results.write_eval(out, results.EvalRecord(run_id, "ckpt-x", "tabletop-mini", 0, "local-a",
                                                   complete=complete), rows)
        (out / run_id / "eval_spec.json").write_text('{"tasks": ["lift", ')
    return prepare


def _write(rel, content: bytes | str, then=None):
    def prepare(d, world):
        if then is not None:
            then(d, world)
        path = d / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return prepare


def _episodes_not_utf8(d, world):
    from harness import results

    results.write_run(d / "results", results.RunRecord("eval-x", "eval", config={}, tags={}))
    results.write_eval(d / "results", results.EvalRecord("eval-x", "ckpt-x", "tabletop-mini", 0, "local-a"))
    (d / "results" / "eval-x" / "episodes.jsonl").write_bytes(b'{"task": "caf\xe9"}\n')


def _episodes_nan(d, world):
    from harness import results

    results.write_run(d / "results", results.RunRecord("eval-x", "eval", config={}, tags={}))
    results.write_eval(d / "results", results.EvalRecord("eval-x", "ckpt-x", "tabletop-mini", 0, "local-a"))
    (d / "results" / "eval-x" / "episodes.jsonl").write_text(
        '{"task": "lift", "suite": "tabletop-mini", "episode": 0, "seed": 0, "success": true, "steps": 3, '
        '"return": NaN, "wall_s": 0.1}\n')


def _spec(body: str):
    return _write("spec.yaml", body)


T, P, R, D = "{dir}", "{policy}", "{run}", "{dataset}"
RESUME = ["train", "--preset", "tiny", "--run-dir", R, "data.dataset={world}/dataset", "train.steps=2", "train.checkpoint_every=1",
          "train.per_device_batch=2", "train.batch_size=2", "track.wandb=disabled", "align.weight=0"]
EVAL = ["eval", P, "--out", f"{T}/out"]

ROWS = [
    # --- config values outside their declared range (harness/config_ranges.py) ---
    Row("lr-negative", ["config", "train.lr=-1"], r"train\.lr must be > 0"),
    Row("lr-nan", ["config", "train.lr=.nan"], r"train\.lr must be"),
    Row("steps-zero", ["config", "train.steps=0"], r"train\.steps must be >= 1"),
    Row("steps-negative", ["config", "train.steps=-5"], r"train\.steps"),
    Row("steps-huge", ["config", "train.steps=100000000000000000000000000"], r"train\.steps"),
    Row("steps-float-text", ["config", "train.steps=1e26"], r"train\.steps must be an integer"),
    Row("batch-zero", ["config", "train.batch_size=0"], r"train\.batch_size"),
    Row("per-device-batch-zero", ["config", "train.per_device_batch=0"], r"train\.per_device_batch"),
    Row("checkpoint-every-zero", ["config", "train.checkpoint_every=0"], r"train\.checkpoint_every"),
    Row("log-every-zero", ["config", "train.log_every=0"], r"train\.log_every"),
    Row("image-size-zero", ["config", "model.image_size=0"], r"model\.image_size"),
    Row("flow-steps-huge", ["config", "model.head.flow_steps=1000000000000"], r"model\.head\.flow_steps"),
    Row("seeds-empty", ["config", "eval.seeds=[]"], r"eval\.seeds must name at least one"),
    Row("unknown-key", ["config", "train.stepz=3"], r"did you mean 'train\.steps'"),
    Row("train-steps-zero", ["train", "--run-dir", f"{T}/run", f"data.dataset={D}", "train.steps=0", "align.weight=0"], r"train\.steps",
        _copy("dataset")),
    Row("train-name-escapes", ["train", f"out_dir={T}/runs", "name=../../escape", f"data.dataset={D}"], r"name",
        _copy("dataset")),
    Row("init-image-size-zero", ["init", "--out", f"{T}/p", "model.image_size=0"], r"model\.image_size"),
    Row("init-image-size-off-the-patch-grid", ["init", "--out", f"{T}/p", "model.image_size=48"],
        r"model\.image_size=48 must be a multiple of 32"),
    # --- arguments outside their range ---
    Row("teacher-init-image-size-zero", ["teacher", "init", "vjepa2-ac", f"{T}/t", "--image-size", "0"],
        r"--image-size: must be >= 1"),
    Row("cache-batch-zero", ["cache", "build", "--teacher", "x", "--weights", "x", "--out", f"{T}/c",
                             "--batch-size", "0"], r"--batch-size: must be >= 1"),
    Row("cache-chunk-zero", ["cache", "build", "--teacher", "x", "--weights", "x", "--out", f"{T}/c",
                             "--chunk-size", "0"], r"--chunk-size: must be >= 1"),
    Row("experts-episodes-zero", ["data", "experts", "--episodes", "0"], r"--episodes: must be >= 1"),
    Row("generate-episodes-zero", ["data", "generate", "--out", f"{T}/ds", "--episodes", "0"], r"--episodes"),
    Row("latency-iters-zero", ["bench", "latency", "--iters", "0"], r"--iters: must be >= 1"),
    Row("variance-power", ["variance", "--power", "2"], r"--power: must be between 0 and 1"),
    Row("variance-alpha", ["variance", "--alpha", "-1"], r"--alpha"),
    Row("serve-port-huge", ["serve", P, "--port", "99999"], r"--port: 99999 is not a port"),
    Row("serve-port-negative", ["serve", P, "--port", "-1"], r"--port"),
    Row("eval-tag", [*EVAL, "--tag", "foo"], r"--tag 'foo': expected KEY=VALUE", _copy("policy")),
    # --- damaged checkpoints and policies ---
    Row("eval-weights-empty", EVAL, r"policy weights .*model\.safetensors",
        _damage("policy", "model.safetensors", "empty")),
    Row("eval-weights-truncated", EVAL, r"model\.safetensors' " + CHANGED,
        _damage("policy", "model.safetensors", "truncate")),
    Row("eval-weights-huge-header", EVAL, r"model\.safetensors' " + CHANGED,
        _damage("policy", "model.safetensors", "huge-header")),
    Row("export-weights-truncated", ["export", P, f"{T}/exported"], r"model\.safetensors",
        _damage("policy", "model.safetensors", "truncate")),
    Row("serve-weights-truncated", ["serve", P, "--port", "0"], r"model\.safetensors",
        _damage("policy", "model.safetensors", "truncate")),
    Row("eval-weights-flipped", EVAL, r"model\.safetensors' does not match the digest",
        _damage("policy", "model.safetensors", "flip")),
    Row("export-weights-flipped", ["export", P, f"{T}/exported"], r"model\.safetensors' does not match the digest",
        _damage("policy", "model.safetensors", "flip")),
    Row("serve-weights-flipped", ["serve", P, "--port", "0"], r"model\.safetensors' does not match the digest",
        _damage("policy", "model.safetensors", "flip")),
    Row("policy-config-json-flipped", EVAL, r"backbone/config\.json' " + CHANGED,
        _damage("policy", "backbone/config.json", "truncate")),
    Row("policy-tokenizer-json-flipped", EVAL, r"backbone/tokenizer\.json' " + CHANGED,
        _damage("policy", "backbone/tokenizer.json", "flip")),
    Row("policy-normalization-flipped", EVAL, r"normalization\.json' " + CHANGED,
        _damage("policy", "normalization.json", "garbage")),
    Row("policy-weights-nan", EVAL, r"model\.safetensors': tensor 'head\..*' holds 1 non-finite",
        _rewritten("policy", "model.safetensors", _nan_head_weight)),
    # a writer's whole file (digest recorded) that still does not fit the model: one line naming the tensor
    Row("policy-weights-tensor-missing", EVAL, r"model\.safetensors.*head\.", _rewritten("policy", "model.safetensors",
                                                                                     _drop_a_head_tensor)),
    Row("policy-weights-tensor-misshaped", EVAL, r"model\.safetensors.*head\.", _rewritten("policy", "model.safetensors",
                                                                                       _misshape_a_head_tensor)),
    Row("policy-normalization-nan", EVAL, r"normalization\.json': action\.stats\.mean\[0\] is nan",
        _rewritten("policy", "normalization.json", _nan_stats)),
    Row("export-onto-itself", ["export", P, P], r"export would overwrite its source", _copy("policy")),
    Row("export-onto-another-artefact", ["export", P, f"{T}/run"], r"export target .*run' already holds other files",
        lambda d, w: (_copy("policy")(d, w), _copy("run")(d, w))),
    Row("eval-spec-broken-finished", EVAL, r"eval_spec\.json' is not valid JSON", _eval_spec_broken(True)),
    Row("eval-spec-broken-resumed", EVAL, r"eval_spec\.json' is not valid JSON", _eval_spec_broken(False)),
    Row("policy-json-corrupt", EVAL, r"policy\.json' is not valid JSON", _damage("policy", "policy.json", "truncate")),
    Row("resume-optimizer-garbage", RESUME, r"optimizer state .*optimizer\.pt",
        _damage("run", "checkpoints/*/optimizer.pt", "garbage")),
    Row("resume-weights-truncated", RESUME, r"checkpoint weights .*model\.safetensors",
        _damage("run", "checkpoints/*/policy/model.safetensors", "truncate")),
    Row("resume-trainer-json-corrupt", RESUME, r"trainer\.json' " + CHANGED,
        _damage("run", "checkpoints/*/trainer.json", "truncate")),
    Row("resume-optimizer-flipped", RESUME, r"optimizer\.pt' does not match the digest",
        _damage("run", "checkpoints/*/optimizer.pt", "flip")),
    Row("resume-rng-flipped", RESUME, r"rng_rank0\.pt' does not match the digest",
        _damage("run", "checkpoints/*/rng_rank0.pt", "flip")),
    Row("resume-weights-flipped", RESUME, r"checkpoint weights .*model\.safetensors' does not match the digest",
        _damage("run", "checkpoints/*/policy/model.safetensors", "flip")),
    Row("resume-trainer-step-forged", RESUME, r"trainer\.json' says step 1, but its folder is step 2",
        _rewritten("run", "checkpoints/step_00000002/trainer.json", _forged_step)),
    Row("resume-done-json-broken", RESUME, r"done\.json' is not valid JSON", _write("run/done.json", "{\"steps\": 2", _copy("run"))),
    Row("resume-config-yaml-not-utf8", RESUME, r"config\.yaml' is not UTF-8", _damage("run", "config.yaml", "not-utf8")),
    # --- damaged teachers: every reader of a teacher folder checks it first ---
    *[Row(f"cache-teacher-{name}-{how}", ["cache", "build", f"{T}/c", "--teacher", name, "--weights", f"{T}/{folder}",
                                          "--dataset", D, *extra], rf"teacher file .*{re.escape(rel)}' " + CHANGED,
          lambda d, w, folder=folder, rel=rel, how=how: (_copy("dataset")(d, w), _damage(folder, rel, how)(d, w)))
      for name, folder, rel, how, extra in (
          ("thaw-wm", "wm", "model.safetensors", "flip", ["model.image_size=16"]),
          ("thaw-wm", "wm", "teacher.json", "truncate", ["model.image_size=16"]),
          ("cosmos3-nano", "tc", "model.safetensors", "flip", ["--layer", "2"]),
          ("cosmos3-nano", "tc", "config.json", "garbage", ["--layer", "2"]),
          ("vjepa2-ac", "tv", "vjepa2-ac.pt", "flip", []),
          ("fast-wam", "tf", "transformer/diffusion_pytorch_model.safetensors", "flip", ["--layer", "2"]),
          ("fast-wam", "tf", "vae/diffusion_pytorch_model.safetensors", "delete", ["--layer", "2"]))],
    Row("teacher-bench-weights-flipped", ["teacher", "bench", "cosmos3-nano", f"{T}/tc", "--image-size", "32", "--layer", "2"],
        r"teacher file .*tc/model\.safetensors' does not match the digest", _damage("tc", "model.safetensors", "flip")),
    # --- damaged datasets ---
    Row("dataset-parquet-missing", ["data", "info", D], r"dataset file .*\.parquet",
        _damage("dataset", "data/*/*.parquet", "delete")),
    Row("dataset-parquet-truncated", ["data", "info", D], r"dataset file .*\.parquet' " + CHANGED,
        _damage("dataset", "data/*/*.parquet", "truncate")),
    Row("dataset-video-missing", ["data", "show", D, "--out", f"{T}/strip.png"], r"video .*\.mp4' " + CHANGED,
        _damage("dataset", "videos/*/*/*.mp4", "delete")),
    Row("dataset-parquet-flipped", ["data", "info", D], r"dataset file .*\.parquet' does not match the digest",
        _damage("dataset", "data/*/*.parquet", "flip")),
    Row("dataset-video-flipped", ["data", "show", D, "--out", f"{T}/strip.png"], r"video .*\.mp4' does not match the digest",
        _damage("dataset", "videos/*/*/*.mp4", "flip")),
    Row("generate-seed-negative", ["data", "generate", "--out", f"{T}/ds", "--seed", "-1"], r"--seed: must be >= 0"),
    Row("generate-settings-broken", ["data", "generate", "--out", D, "--episodes", "1"],
        r"thaw_generate\.json' is not valid JSON", _write("dataset/meta/thaw_generate.json", '{"tasks": [', _copy("dataset"))),
    Row("digest-manifest-broken", ["data", "info", D], r"digests\.json' is damaged",
        _damage("dataset", "digests.json", "truncate")),
    Row("tables-episodes-missing-lines", ["tables", "--results", f"{T}/results", "--out", f"{T}/tables"],
        r"episodes\.jsonl' is \d+ bytes, but \d+ were written", _eval_missing_lines),
    Row("variance-episodes-missing-lines", ["variance", "--results", f"{T}/results"],
        r"episodes\.jsonl' is \d+ bytes, but \d+ were written", _eval_missing_lines),
    Row("tables-eval-seed-edited", ["tables", "--results", f"{T}/results", "--out", f"{T}/tables"],
        r"evaluation record '.*eval\.json' " + CHANGED, _eval_record_edited("eval.json", lambda r: r.update(eval_seed=1))),
    Row("tables-run-config-edited", ["tables", "--results", f"{T}/results", "--out", f"{T}/tables"],
        r"run record '.*run\.json' " + CHANGED, _eval_record_edited("run.json", lambda r: r["config"]["align"].update(weight=0.5))),
    Row("variance-spec-count-edited", ["variance", "--results", f"{T}/results"],
        r"evaluation spec '.*eval_spec\.json' " + CHANGED, _eval_record_edited("eval_spec.json",
                                                                            lambda r: r.update(episodes_per_task=1))),
    Row("tables-membership-edited", ["tables", "--results", f"{T}/results", "--out", f"{T}/tables"],
        r"run membership '.*memberships/\w+\.json' " + CHANGED,
        _eval_record_edited("memberships/*.json", lambda r: r.update(study="main"))),
    # --- values no setting or argument takes ---
    Row("override-5000-digits", ["config", "train.steps=" + "9" * 5000], r"train\.steps: the value has 5000 characters"),
    Row("views-twice", ["config", "model.views=[agentview,agentview]"], r"model\.views names 'agentview' twice"),
    Row("train-unknown-task", ["train", "--run-dir", f"{T}/run", "data.tasks=[nosuchtask]"], r"unknown task 'nosuchtask'"),
    Row("show-frames-zero", ["data", "show", D, "--frames", "0", "--out", f"{T}/s.png"], r"--frames: must be >= 1",
        _copy("dataset")),
    Row("teacher-lr-negative", ["teacher", "train", "--out", f"{T}/t", "--lr", "-1"], r"--lr: must be a finite number > 0"),
    Row("teacher-steps-zero", ["teacher", "train", "--out", f"{T}/t", "--steps", "0"], r"--steps: must be >= 1"),
    Row("teacher-horizon-past-every-episode", ["teacher", "train", "--out", f"{T}/t", "--dataset", D, "--horizon", "50",
                                               "--steps", "1"], r"--horizon 50 is not shorter than the longest episode \(12 frames\)",
        _copy("dataset")),
    Row("cache-layer-not-the-teachers", ["cache", "build", f"{T}/c", "--teacher", "thaw-wm", "--weights", f"{T}/wm",
                                         "--layer", "999", "--dataset", D], r"one readable layer, 'latent'; --layer 999",
        lambda d, w: (_copy("dataset")(d, w), (d / "wm").mkdir())),
    # a layer outside the teacher folder's depth: refused from its config, before the dataset or a cache is touched
    *[Row(f"cache-layer-{name}-{layer}", ["cache", "build", f"{T}/c", "--teacher", name, "--weights", f"{T}/{folder}",
                                          f"--layer={layer}", "--dataset", D, "--force"], expect,
          lambda d, w, folder=folder: (_copy("dataset")(d, w), _copy(folder)(d, w),
                                       (d / "dataset" / "digests.json").unlink(),  # a foreign dataset: no digests yet
                                       _write("c/features.f16", "a finished cache --force would replace")(d, w)))
      for name, folder, layer, expect in (
          ("cosmos3-nano", "tc", "999", r"teacher cosmos3-nano in .*tc': --layer=999 is out of range: this backbone "
                                        r"has 4 layers \(use 0\.\.4.*the paper's teacher has 36 LM layers"),
          ("cosmos3-nano", "tc", "-999", r"--layer=-999 is out of range: this backbone has 4 layers"),
          ("cosmos3-nano", "tc", "latent", r"--layer must be an integer or one of .*got 'latent'"),
          ("fast-wam", "tf", "999", r"has 4 DiT blocks: --layer 999 is none of them \(use a block 1\.\.4\); "
                                    r"the paper's teacher has 30 DiT blocks"),
          ("fast-wam", "tf", "0", r"--layer 0 is none of them \(use a block 1\.\.4\)"),
          ("fast-wam", "tf", "final", r"--layer 'final' is none of them"),
          ("vjepa2-ac", "tv", "999", r"tv' has 2 predictor blocks: --layer 999 is none of them \(use predictor_norm "
                                     r"or a block 1\.\.2\); the paper's teacher has 24 predictor blocks"),
          ("vjepa2-ac", "tv", "0", r"--layer 0 is none of them \(use predictor_norm or a block 1\.\.2\)"),
      )],
    Row("teacher-horizon-zero", ["teacher", "train", "--out", f"{T}/t", "--horizon", "0"], r"--horizon: must be >= 1"),
    Row("search-timeout-negative", ["search", "x", "--timeout", "-5"], r"--timeout: must be a finite number > 0"),
    Row("variance-gain-negative", ["variance", "--gain", "-5"], r"--gain: must be a finite number > 0"),
    Row("report-stage-times-missing", ["report", "--results", f"{T}", "--group", "a:align.weight=0", "--stage-times",
                                       f"{T}/nosuch.json"], r"nosuch\.json' cannot be read"),
    Row("report-figure-missing", ["report", "--results", f"{T}", "--group", "a:align.weight=0", "--figure",
                                  f"{T}/nosuch.png"], r"--figure .*nosuch\.png' does not exist"),
    Row("trials-csv-trial-text", ["trials", "import", "--results", f"{T}/results", f"{T}/t.csv"],
        r"t\.csv:2: trial must be a whole number", _write("t.csv", "policy,task,platform,success,trial\np,lift,franka,1,two\n")),
    Row("trials-csv-trial-negative", ["trials", "import", "--results", f"{T}/results", f"{T}/t.csv"],
        r"t\.csv:2: trial must be a whole number", _write("t.csv", "policy,task,platform,success,trial\np,lift,franka,1,-3\n")),
    Row("trials-csv-duplicate", ["trials", "import", "--results", f"{T}/results", f"{T}/t.csv"],
        r"trial 0 of policy 'p', task 'lift', platform 'franka' is already recorded",
        _write("t.csv", "policy,task,platform,success,trial\np,lift,franka,1,0\n",
               _write("results/trials.jsonl", '{"policy": "p", "task": "lift", "platform": "franka", "trial": 0, '
                                             '"success": true, "note": ""}\n'))),
    Row("trials-jsonl-trial-text", ["trials", "show", "--results", f"{T}/results"], r"trials\.jsonl:1: trial must be",
        _write("results/trials.jsonl", '{"policy": "p", "task": "lift", "platform": "franka", "trial": "x", '
                                       '"success": true, "note": ""}\n')),
    Row("trials-jsonl-trial-negative", ["trials", "show", "--results", f"{T}/results"],
        r"trials\.jsonl:1: trial must be a whole number >= 0, got -3",
        _write("results/trials.jsonl", '{"policy": "p", "task": "lift", "platform": "franka", "trial": -3, '
                                       '"success": true, "note": ""}\n')),
    Row("teacher-init-over-a-teacher", ["teacher", "init", "fast-wam", f"{T}/tc"], r"--out '.*tc' already holds files",
        _copy("tc")),
    Row("teacher-train-over-a-teacher", ["teacher", "train", "--out", f"{T}/tc", "--dataset", D, "--steps", "1"],
        r"--out '.*tc' already holds files", lambda d, w: (_copy("tc")(d, w), _copy("dataset")(d, w))),
    Row("curves-nan-line", ["curves", f"{T}/r", "--out", f"{T}/c"], r"metrics\.jsonl: step 1 has action_loss=nan",
        _write("r/metrics.jsonl", '{"step": 0, "action_loss": 1.0}\n{"step": 1, "action_loss": NaN}\n')),
    Row("curves-garbage-line", ["curves", f"{T}/r", "--out", f"{T}/c"], r"metrics\.jsonl: row 2 is not a metrics record",
        _write("r/metrics.jsonl", '{"step": 0, "action_loss": 1.0}\n[1, 2]\n')),
    # --- text that is not UTF-8, YAML that is not YAML ---
    Row("config-not-utf8", ["config", "--config", f"{T}/bad.yaml"], r"bad\.yaml' is not UTF-8", _write("bad.yaml", NOT_UTF8)),
    Row("config-yaml-syntax", ["config", "--config", f"{T}/bad.yaml"], r"bad\.yaml' is not valid YAML at line",
        _write("bad.yaml", "train: {steps: [1,\n")),
    Row("spec-not-utf8", ["sweep", "plan", f"{T}/spec.yaml"], r"spec\.yaml' is not UTF-8", _spec(NOT_UTF8)),
    Row("episodes-not-utf8", ["tables", "--results", f"{T}/results", "--out", f"{T}/tables"],
        r"episodes\.jsonl' is not UTF-8", _episodes_not_utf8),
    Row("episodes-nan", ["tables", "--results", f"{T}/results", "--out", f"{T}/tables"], r"episodes\.jsonl.*finite",
        _episodes_nan),
    Row("trials-csv-not-utf8", ["trials", "import", "--results", f"{T}/results", f"{T}/t.csv"], r"t\.csv: not UTF-8",
        _write("t.csv", b"policy,task,platform,success\ncaf\xe9,lift,franka,1\n")),
    Row("profile-yaml-syntax", ["sweep", "plan", "tiny-main", "--root", f"{T}/sweeps", "--profile", f"{T}/p.yaml"],
        r"p\.yaml' is not valid YAML", _write("p.yaml", "stages: [\n")),
    # --- search specs ---
    Row("search-yaml-syntax", ["search", f"{T}/spec.yaml", "--root", f"{T}/s"], r"spec\.yaml' is not valid YAML",
        _spec("space: {train.lr: {type: float\n")),
    Row("search-trials-text", ["search", f"{T}/spec.yaml", "--root", f"{T}/s"], r"trials must be an integer",
        _spec("space: {train.lr: {type: float, low: 0.001, high: 0.01}}\ntrials: abc\n")),
    Row("search-grid-step-zero", ["search", f"{T}/spec.yaml", "--root", f"{T}/s"], r"step must be a number > 0",
        _spec("sampler: grid\nspace: {train.steps: {type: int, low: 1, high: 4, step: 0}}\n")),
    Row("search-space-outside-field-range", ["search", f"{T}/spec.yaml", "--root", f"{T}/s"],
        r"space\.train\.lr reaches -0\.1, outside the field's range \(train\.lr must be > 0",
        _spec("space: {train.lr: {type: float, low: -0.1, high: 0.01}}\n")),
    Row("search-objective-list", ["search", f"{T}/spec.yaml", "--root", f"{T}/s"], r"objective must be a mapping",
        _spec("space: {train.lr: {type: float, low: 0.001, high: 0.01}}\nobjective: [val_action_mse]\n")),
    # refused before any stage runs
    Row("reproduce-train-seed-twice", ["reproduce", "--out", f"{T}/repro", "--train-seeds", "3", "3"],
        r"reproduce\.train_seeds names 3 twice"),
    Row("reproduce-train-seed-negative", ["reproduce", "--out", f"{T}/repro", "--train-seeds", "-1"],
        r"reproduce\.train_seeds\[0\] must be >= 0"),
    Row("reproduce-train-seed-text", ["reproduce", "--out", f"{T}/repro", "--train-seeds", "one"],
        r"--train-seeds: invalid int value: 'one'"),
    # --- paths ---
    Row("init-out-is-a-file", ["init", "--out", f"{T}/file"], r"file", _write("file", "x")),
    Row("init-out-under-a-file", ["init", "--out", f"{T}/file/policy"], r"file", _write("file", "x")),
]


def _tree(folder: Path) -> dict[str, tuple[int, int]]:
    # a writer's lock file (harness.locks: an empty hidden sibling) is no artefact: a refused
    # command may leave one, as any claimant does
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(folder.rglob("*"))
            if p.is_file() and not (p.name.startswith(".") and p.name.endswith(".lock"))} | {str(p.relative_to(folder)) + "/": (0, 0) for p in folder.rglob("*") if p.is_dir()}


@pytest.mark.parametrize("row", ROWS, ids=[r.id for r in ROWS])
def test_bad_input_is_one_line_and_changes_nothing(row, world, tmp_path, capsys):
    if row.prepare is not None:
        row.prepare(tmp_path, world)
    subs = {"{dir}": str(tmp_path), "{policy}": str(tmp_path / "policy"), "{run}": str(tmp_path / "run"),
            "{dataset}": str(tmp_path / "dataset"), "{world}": str(world)}
    argv = [re.sub(r"\{\w+\}", lambda m: subs[m.group(0)], a) for a in row.argv]
    before = _tree(tmp_path)
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's usage errors exit from inside the parser
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, (row.id, err)
    assert len(err) == 1, (row.id, err)
    assert re.search(row.expect, err[0]), (row.id, err[0])
    assert "Traceback" not in err[0]
    assert _tree(tmp_path) == before, row.id


def test_serve_on_a_port_in_use_or_a_bad_host_is_one_line(world, capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        for argv, expect in ((["--port", str(port)], f"127.0.0.1:{port}"),
                             (["--host", "no-such-host.invalid", "--port", "0"], "no-such-host.invalid")):
            assert main(["serve", str(world / "policy"), *argv]) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and "cannot serve on" in err[0] and expect in err[0], err


def test_every_verb_help_renders():
    import argparse

    from harness.cli import build_parser

    def walk(parser, path):
        parser.format_help()  # raises on a bad help string (e.g. an unescaped %)
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, [*path, name])

    walk(build_parser(), ["thaw"])


def test_overrides_may_follow_options(world, tmp_path):
    from harness.cli import build_parser, parse

    args = parse(build_parser(), ["eval", str(world / "policy"), "--out", str(tmp_path), "eval.episodes_per_task=1"])
    assert args.overrides == ["eval.episodes_per_task=1"] and args.out == str(tmp_path)
    with pytest.raises(SystemExit):
        parse(build_parser(), ["eval", str(world / "policy"), "--bogus"])
    # a list option keeps its counts and hands the overrides after it on
    args = parse(build_parser(), ["bench", "eval", str(world / "policy"), "--workers", "1", "2", "eval.max_steps=5"])
    assert args.workers == [1, 2] and args.overrides == ["eval.max_steps=5"]


def test_a_closed_pipe_ends_quietly():
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "presets"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # `| head -0`: the reader is gone before the first line
    err = proc.stderr.read().decode()
    assert proc.wait(60) == 141 and "Traceback" not in err and "BrokenPipe" not in err, err


def test_a_failed_train_start_leaves_no_config_behind(world, tmp_path, capsys):
    import json

    run = tmp_path / "run"
    assert main(["train", "--run-dir", str(run), f"data.dataset={tmp_path / 'missing'}", "train.steps=1"]) == 2
    assert not (run / "config.yaml").exists()
    # a missing video, NaN statistics, widths the model does not take: refused before config.yaml
    base = ["train", "--run-dir", str(run), "train.steps=1", "train.per_device_batch=2", "train.batch_size=2",
            "track.wandb=disabled", "align.weight=0"]
    _damage("dataset", "videos/*/*/*.mp4", "delete")(tmp_path / "a", world)
    shutil.copytree(world / "dataset", tmp_path / "b" / "dataset")
    stats_path = tmp_path / "b" / "dataset" / "meta" / "stats.json"
    stats = json.loads(stats_path.read_text())
    stats["action"]["mean"][0] = float("nan")
    stats_path.write_text(json.dumps(stats))
    for extra, expect in (([f"data.dataset={tmp_path / 'a' / 'dataset'}"], r"video .*\.mp4' is missing"),
                          ([f"data.dataset={tmp_path / 'b' / 'dataset'}"], r"statistic 'mean' in meta/stats\.json"),
                          ([f"data.dataset={world / 'dataset'}", "model.head.state_dim=5"],
                           r"has state width 9, the model takes 5; set model\.head\.state_dim=9")):
        capsys.readouterr()
        assert main([*base, *extra]) == 2, extra
        assert re.search(expect, capsys.readouterr().err), extra
        assert not (run / "config.yaml").exists(), extra
    shutil.copytree(world / "dataset", tmp_path / "dataset")
    assert main(["train", "--run-dir", str(run), f"data.dataset={tmp_path / 'dataset'}", "train.steps=1",
                 "train.per_device_batch=2", "train.batch_size=2", "track.wandb=disabled", "align.weight=0"]) == 0


def test_a_changed_video_stops_training_where_it_is_read(world, tmp_path, capsys):
    """Frames are verified when their file is first opened (not all at the start): the step that
    would read a changed video stops the run in one line naming it, and no checkpoint is written."""
    _damage("dataset", "videos/*/*/*.mp4", "flip")(tmp_path, world)
    capsys.readouterr()
    code = main(["train", "--run-dir", str(tmp_path / "run"), f"data.dataset={tmp_path / 'dataset'}", "train.steps=1",
                 "train.per_device_batch=2", "train.batch_size=2", "track.wandb=disabled", "align.weight=0"])
    err = [line for line in capsys.readouterr().err.replace("\r", "\n").splitlines() if "error" in line]
    assert code == 2 and len(err) == 1 and re.search(r"video .*\.mp4' does not match the digest", err[0]), err
    assert not (tmp_path / "run" / "checkpoints").exists() or not any((tmp_path / "run" / "checkpoints").iterdir())


def test_a_second_trainer_or_a_symlinked_alias_is_refused(world, tmp_path):
    """One writer per run folder, whatever path names it: a process holding the folder's claim
    refuses a second `thaw train`, also one given through a symlink to it."""
    shutil.copytree(world / "run", tmp_path / "run")
    (tmp_path / "run" / "done.json").unlink()  # unfinished: a second trainer would resume it
    (tmp_path / "alias").symlink_to(tmp_path / "run")
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from harness.locks import acquire_claim; "
        f"acquire_claim({str(tmp_path / 'run')!r}, 'training run'); print('held', flush=True); time.sleep(60)")],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        for folder in ("run", "alias"):
            proc = subprocess.run([sys.executable, "-m", "harness.cli", *[
                a.replace("{run}", str(tmp_path / folder)).replace("{world}", str(world)) for a in RESUME]],
                capture_output=True, text=True, timeout=120)
            err = proc.stderr.strip().splitlines()
            assert proc.returncode == 2 and len(err) == 1, (folder, proc.stderr)
            assert "is being written by another process" in err[0] and str(tmp_path / "run") in err[0], err
    finally:
        holder.kill()
        holder.wait()


def test_a_dataset_without_digests_gets_them_at_first_use(world, tmp_path, capsys):
    """A dataset another tool wrote carries no digests: its first reader records them and says so;
    a later change to a data file is then refused like one of ours."""
    from harness import integrity
    from harness.data.lerobot_read import LeRobotDataset

    shutil.copytree(world / "dataset", tmp_path / "dataset")
    (tmp_path / "dataset" / integrity.MANIFEST).unlink()
    capsys.readouterr()
    LeRobotDataset(tmp_path / "dataset")
    note = capsys.readouterr().err
    assert "carries no digests (written by another tool)" in note and "at first use" in note, note
    manifest = integrity.read_manifest(tmp_path / "dataset")
    assert manifest["source"] == "first-use" and any(k.endswith(".mp4") for k in manifest["files"])
    LeRobotDataset(tmp_path / "dataset")
    assert capsys.readouterr().err == ""  # recorded once
    _damage("dataset", "data/*/*.parquet", "flip")(tmp_path / "again", tmp_path)
    with pytest.raises(integrity.IntegrityError, match=r"\.parquet' does not match the digest"):
        LeRobotDataset(tmp_path / "again" / "dataset")



@pytest.fixture
def small_disk(tmp_path):
    """A 1 MB tmpfs (needs the right to mount: root, as on the CI machines; skipped elsewhere)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_full_or_read_only_disk_is_one_line_naming_the_path(world, small_disk, capsys):
    def run(argv):
        capsys.readouterr()
        code = main(argv)
        err = [line for line in capsys.readouterr().err.replace("\r", "\n").splitlines() if "error" in line]
        return code, err

    code, err = run(["export", str(world / "policy"), str(small_disk / "out")])
    assert code == 2 and len(err) == 1 and "no space left on the device writing" in err[0], err
    assert "bytes needed" in err[0] and str(small_disk) in err[0]
    assert not list(small_disk.iterdir())  # nothing half-written is left
    code, err = run(["train", "--run-dir", str(small_disk / "run"), f"data.dataset={world / 'dataset'}", "train.steps=1",
                     "train.per_device_batch=2", "train.batch_size=2", "track.wandb=disabled", "align.weight=0"])
    assert code == 2 and len(err) == 1 and "no space left on the device" in err[0] and str(small_disk) in err[0], err
    assert not list((small_disk / "run" / "checkpoints").glob("step_*"))
    for leftover in list(small_disk.iterdir()):
        shutil.rmtree(leftover) if leftover.is_dir() else leftover.unlink()
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    for argv in (["export", str(world / "policy"), str(small_disk / "out")], ["init", "--out", str(small_disk / "p")]):
        code, err = run(argv)
        assert code == 2 and len(err) == 1 and "the filesystem is read-only" in err[0] and str(small_disk) in err[0], err
