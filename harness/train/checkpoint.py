"""Training checkpoints: one folder per step, written atomically, the last k kept.

    step_00000120/
        policy/          QwenGR00T.save_pretrained (safetensors + config), projector included
        optimizer.pt     optimizer + scheduler state (tensors and plain containers only)
        trainer.json     step, config fingerprint, wandb run id
        rng_rank{r}.pt   torch / numpy / python RNG states of every process

Everything is loaded with `weights_only=True`; nothing user-supplied is unpickled.
Weights and optimizer state are full (unsharded) states, so a checkpoint resumes on any number of
ranks; a rank the checkpoint has no RNG state for (resumed on more ranks than wrote it) seeds its
RNGs from (seed, step, rank) instead.
"""

from __future__ import annotations

import hashlib
import io
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

from harness import integrity
from harness.io import atomic_dir, atomic_write_json, load_torch_state

PREFIX = "step_"


def checkpoint_dirs(root: Path) -> list[Path]:
    """Complete checkpoints, oldest first (temporary folders start with '.')."""
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith(PREFIX)
                  and (p / "trainer.json").is_file())


def latest(root: Path) -> Path | None:
    dirs = checkpoint_dirs(root)
    return dirs[-1] if dirs else None


def rng_state() -> dict[str, Any]:
    np_state = np.random.get_state()
    state = {"torch": torch.get_rng_state(), "numpy_keys": torch.from_numpy(np_state[1].copy()),
             "numpy_pos": np_state[2], "python": list(random.getstate()[1]), "python_version": random.getstate()[0]}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(("MT19937", state["numpy_keys"].numpy().astype(np.uint32), state["numpy_pos"], 0, 0.0))
    random.setstate((state["python_version"], tuple(state["python"]), None))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def rng_state_bytes() -> bytes:
    """This process's RNG state, serialized (bytes travel through all_gather_object on any backend)."""
    buf = io.BytesIO()
    torch.save(rng_state(), buf)
    return buf.getvalue()


def save(root: Path, step: int, policy, optimizer, scheduler, trainer: dict[str, Any],
         rng_states: list[bytes], keep_last: int, normalization: dict[str, Any] | None = None,
         model_state: dict[str, torch.Tensor] | None = None, optimizer_state: dict[str, Any] | None = None) -> Path:
    """`normalization` ({"state", "action"}): the dataset's statistics, kept inside the policy folder
    so the checkpoint is self-contained (evaluation and export read them from there).
    `model_state` / `optimizer_state`: the full states gathered from a sharded model (harness.train.fsdp),
    written in the layout the unsharded ones have."""
    final = root / f"{PREFIX}{step:08d}"
    with atomic_dir(final) as tmp:
        policy.save_pretrained(tmp / "policy", state=model_state)
        if normalization is not None:
            from harness.models.normalization import write_normalization

            write_normalization(tmp / "policy", normalization["state"], normalization["action"])
        opt = optimizer_state if optimizer_state is not None else optimizer.state_dict()
        torch.save({"optimizer": opt, "scheduler": scheduler.state_dict()}, tmp / "optimizer.pt")
        for rank, state in enumerate(rng_states):
            (tmp / f"rng_rank{rank}.pt").write_bytes(state)
        atomic_write_json(tmp / "trainer.json", {**trainer, "step": step})
        # the policy folder keeps its own digests (save_pretrained); this one covers the rest
        integrity.record(tmp, [p for p in sorted(tmp.iterdir()) if p.is_file()] + [tmp / "policy" / integrity.MANIFEST])
    for old in checkpoint_dirs(root)[:-keep_last] if keep_last > 0 else []:
        shutil.rmtree(old, ignore_errors=True)
    return final


def saved_world(folder: Path) -> int:
    """How many ranks wrote a checkpoint (trainer.json says; one written before it did: its RNG files)."""
    from harness.io import read_json_file

    world = read_json_file(folder / "trainer.json", "trainer state").get("world_size")
    return int(world) if world is not None else len(list(folder.glob("rng_rank*.pt")))


def load_states(folder: Path, rank: int) -> tuple[dict, dict | None]:
    """(optimizer + scheduler state, this rank's RNG state or None where the checkpoint has no such rank)."""
    opt = load_torch_state(integrity.verify(folder / "optimizer.pt", folder, "optimizer state"), "optimizer state")
    if rank >= saved_world(folder):
        return opt, None
    rng = integrity.verify(folder / f"rng_rank{rank}.pt", folder, "RNG state")
    return opt, load_torch_state(rng, "RNG state")


def verify(folder: Path) -> dict[str, Any]:
    """Check a checkpoint against the digests written with it before resuming from it; -> trainer.json.
    Its step must be the one its folder is named after (a forged or mixed-up trainer state)."""
    from harness.errors import ThawError
    from harness.io import read_json_file

    integrity.verify(folder / "policy" / integrity.MANIFEST, folder, "checkpoint digests")
    integrity.verify(folder / "trainer.json", folder, "trainer state")
    integrity.verify(folder / "policy" / "model.safetensors", folder / "policy", "checkpoint weights")
    trainer = read_json_file(folder / "trainer.json", "trainer state")
    step = trainer.get("step") if isinstance(trainer, dict) else None
    named = int(folder.name.removeprefix(PREFIX))
    if isinstance(step, bool) or not isinstance(step, int) or step != named:
        raise ThawError(f"trainer state '{folder / 'trainer.json'}' says step {step!r}, but its folder is step "
                        f"{named}: the checkpoint is damaged; delete that checkpoint folder to resume from the one before")
    return trainer


def derive_rng_state(seed: int, step: int, rank: int) -> None:
    """Seed this process's torch / numpy / python RNGs from (seed, step, rank): a rank with no saved
    state still resumes the same way every time."""
    value = int.from_bytes(hashlib.sha256(f"thaw-rng/{seed}/{step}/{rank}".encode()).digest()[:8], "little")
    torch.manual_seed(value)  # every CUDA device too
    np.random.seed(value % 2**32)
    random.seed(value)
