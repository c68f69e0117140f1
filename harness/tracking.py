"""Run tracking: `metrics.jsonl` in the run folder is the record; wandb mirrors it.

wandb is optional and never fatal: offline by default (a run directory under the run folder),
online when the user asks, disabled with `track.wandb=disabled` or WANDB_MODE=disabled. The
wandb run id is kept in the run folder so a requeued job continues the same online run.

After a kill and resume, wandb holds every step once. A killed process loses what wandb had not
yet written (often every row: wandb's service buffers), and it may have written steps past the
checkpoint the run resumes from. So a resumed mirror first asks wandb what it already holds (online:
the resumed run's step counter; offline: `wandb leet runs` over the run's earlier offline folders,
wandb's own reader), replays the rows of metrics.jsonl past that step, and from then on skips the
steps wandb holds. Offline, each process writes its own folder under one run id; `wandb sync --id
ID RUN/wandb/offline-run-*` uploads them in start order, as one run. Where wandb's record cannot be
read the run's log says so: syncing may then hold the steps between checkpoint and kill twice.
"""

from __future__ import annotations

import json
import os
import subprocess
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


def offline_steps_held(wandb_dir: Path, run_id: str) -> int:
    """The last step the earlier offline folders of `run_id` hold (-1: none), read by wandb's own
    reader (`wandb leet runs`, which knows the transaction log); raises RuntimeError where it cannot."""
    folders = sorted(wandb_dir.glob(f"offline-run-*-{run_id}"))
    if not folders:
        return -1
    out = subprocess.run([sys.executable, "-m", "wandb", "leet", "runs", str(wandb_dir)], capture_output=True,
                         text=True, timeout=120)
    try:
        runs = json.loads(out.stdout)["runs"]
    except (json.JSONDecodeError, KeyError, TypeError):
        last = (out.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"`wandb leet runs` could not read {wandb_dir}: {last}") from None
    names = {f.name for f in folders}
    steps = [r.get("step") for r in runs if r.get("run_key") in names]
    return max((int(x) for x in steps if x is not None), default=-1)


class WandbMirror:
    """Best-effort mirror; every failure turns it off with one warning."""

    def __init__(self, cfg: TrackConfig, run_dir: Path, name: str, config: dict[str, Any], job_type: str = "train"):
        self.run = None
        self.held = -1  # the last step wandb already holds for this run: not logged again
        mode = os.environ.get("WANDB_MODE", cfg.wandb)
        if mode == "disabled":
            return
        try:
            import wandb
        except ImportError:
            return
        id_file = run_dir / WANDB_ID_FILE
        run_id = id_file.read_text().strip() if id_file.is_file() else None
        resumed = run_id is not None
        held, unreadable = -1, None
        if resumed and mode == "offline":  # read before this process's own folder exists
            try:
                held = offline_steps_held(run_dir / "wandb", run_id)
            except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
                unreadable = str(exc)
        try:
            run_id = run_id or uuid.uuid4().hex[:12]  # wandb ids: lowercase letters and digits
            atomic_write_text(id_file, run_id)
            self.run = wandb.init(project=cfg.project, name=name, id=run_id, resume="allow", mode=mode,
                                  dir=str(run_dir), group=cfg.group, job_type=job_type, tags=list(cfg.tags),
                                  config=config, settings=wandb.Settings(silent=True, console="off"))
        except Exception as exc:  # not logged in, no network, ...: the run goes on
            print(f"thaw: wandb mirror off ({type(exc).__name__}: {exc})", file=sys.stderr)
            self.run = None
            return
        if mode == "online" and getattr(self.run, "resumed", False):
            held = int(self.run.step) - 1  # the server's run continues after its last step
        if resumed:
            self._replay(run_dir / "metrics.jsonl", held, unreadable, mode)

    def _replay(self, metrics: Path, held: int, unreadable: str | None, mode: str) -> None:
        """Log the rows of metrics.jsonl wandb does not hold yet; say on the run's log what it holds."""
        rows = [r for r in MetricsLog(metrics).read() if int(r.get("step", -1)) > held]
        self.held = held
        for row in rows:
            self.log(row, int(row["step"]), replay=True)
        upto = "nothing" if held < 0 else f"steps 0-{held}"
        line = (f"thaw: wandb run {self.run.id} resumed ({mode}): wandb held {upto}; {len(rows)} rows replayed "
                f"from metrics.jsonl")
        if mode == "offline":
            line += f"; upload with `wandb sync --id {self.run.id} {metrics.parent / 'wandb'}/offline-run-*`"
        if unreadable:
            line += (f"; the earlier offline records could not be read ({unreadable}), so a sync may hold the steps "
                     f"between the checkpoint and the kill twice: metrics.jsonl is the record")
        print(line, file=sys.stderr, flush=True)

    def log(self, row: dict[str, Any], step: int, replay: bool = False) -> None:
        if not replay and step <= self.held:
            return  # wandb holds this step already (written before the kill; the resumed run recomputes it)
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
