"""Run tracking: `metrics.jsonl` in the run folder is the record; wandb mirrors it.

wandb is optional and never fatal: offline by default (a run directory under the run folder),
online when the user asks, disabled with `track.wandb=disabled` or WANDB_MODE=disabled. The
wandb run id is kept in the run folder so a requeued job continues the same online run.
"""

from __future__ import annotations

import json
import os
import sys
import uuid
from pathlib import Path
from typing import Any

from harness.config_schema import TrackConfig
from harness.io import atomic_write_text

WANDB_ID_FILE = "wandb_id.txt"


class MetricsLog:
    def __init__(self, path: Path):
        self.path = path

    def truncate_after(self, step: int) -> None:
        """Drop rows a killed run logged past its last checkpoint, so resume does not repeat them."""
        rows = self.read()
        kept = [r for r in rows if r.get("step", -1) <= step]
        if len(kept) != len(rows):
            atomic_write_text(self.path, "".join(json.dumps(r) + "\n" for r in kept))

    def append(self, row: dict[str, Any]) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps(row) + "\n")

    def read(self) -> list[dict[str, Any]]:
        if not self.path.is_file():
            return []
        rows = []
        for line in self.path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut short by a kill
                continue
        return rows


class WandbMirror:
    """Best-effort mirror; every failure turns it off with one warning."""

    def __init__(self, cfg: TrackConfig, run_dir: Path, name: str, config: dict[str, Any], job_type: str = "train"):
        self.run = None
        mode = os.environ.get("WANDB_MODE", cfg.wandb)
        if mode == "disabled":
            return
        try:
            import wandb
        except ImportError:
            return
        id_file = run_dir / WANDB_ID_FILE
        run_id = id_file.read_text().strip() if id_file.is_file() else None
        try:
            run_id = run_id or uuid.uuid4().hex[:12]  # wandb ids: lowercase letters and digits
            atomic_write_text(id_file, run_id)
            self.run = wandb.init(project=cfg.project, name=name, id=run_id, resume="allow", mode=mode,
                                  dir=str(run_dir), group=cfg.group, job_type=job_type, tags=list(cfg.tags),
                                  config=config, settings=wandb.Settings(silent=True, console="off"))
        except Exception as exc:  # not logged in, no network, ...: the run goes on
            print(f"thaw: wandb mirror off ({type(exc).__name__}: {exc})", file=sys.stderr)
            self.run = None

    def log(self, row: dict[str, Any], step: int) -> None:
        if self.run is not None:
            try:
                self.run.log(row, step=step)
            except Exception as exc:
                print(f"thaw: wandb mirror off ({type(exc).__name__}: {exc})", file=sys.stderr)
                self.run = None

    def finish(self) -> None:
        if self.run is not None:
            try:
                self.run.finish()
            except Exception:
                pass
            self.run = None
