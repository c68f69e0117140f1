"""One demonstration in memory, and its staging file (.npz) used while generating."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harness.io import atomic_write


@dataclass
class Episode:
    """T frames: frame t holds the observation before action t was executed."""

    instruction: str  # LeRobot calls this the episode's "task"
    state: np.ndarray  # float32 [T, S]
    action: np.ndarray  # float32 [T, A]
    images: dict[str, np.ndarray]  # camera name -> uint8 [T, H, W, 3]
    meta: dict = field(default_factory=dict)  # task name, seed, success, ...
    # float32 [T, 3]: the moved object's world position at each frame (play corpora record it;
    # LeRobot's "observation.environment_state"), None where not recorded
    env_state: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.action)

    def save(self, path: str | Path) -> Path:
        arrays = {"state": self.state, "action": self.action}
        if self.env_state is not None:
            arrays["env_state"] = self.env_state
        arrays.update({f"image/{k}": v for k, v in self.images.items()})
        header = json.dumps({"instruction": self.instruction, "meta": self.meta})

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:  # a file object, so numpy does not append ".npz"
                np.savez_compressed(f, header=np.array(header), **arrays)

        return atomic_write(path, write)

    @classmethod
    def load(cls, path: str | Path) -> Episode:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(str(z["header"]))
            images = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith("image/")}
            env_state = z["env_state"] if "env_state" in z.files else None
            return cls(header["instruction"], z["state"], z["action"], images, header["meta"], env_state)
