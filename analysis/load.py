"""Read a results store (harness.results) into pandas DataFrames.

    res = load_results("results/")
    res.runs      one row per run (train and eval): run_id, kind, every config key as a dotted
                  column ("align.weight", "model.backbone.family"), tags as "tag.<name>",
                  checkpoint fields as "checkpoint.<name>", and for eval runs the eval record
                  (benchmark, eval_seed, device_slot, checkpoint_id, "device.<name>")
    res.evals     the eval runs of `runs`
    res.episodes  one row per episode: run_id, suite, task, episode, seed, success, steps, return, wall_s,
                  end_reason; by default only episodes that reached an outcome (see `errors`)
    res.errors    the episodes that ended in an error (simulator, policy, server, non-finite action,
                  client): apart from success rates, or kept in `episodes` as failures on request
    res.trials    real-robot trials (analysis.trials)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from harness import results as store

EPISODE_COLUMNS = ["run_id", *store.EPISODE_FIELDS, "end_reason"]
RUN_COLUMNS = ["run_id", "kind", "created", "benchmark", "eval_seed", "device_slot", "checkpoint_id"]


def flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1}; lists become tuples so columns stay hashable."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        elif isinstance(value, list):
            out[name] = tuple(value)
        else:
            out[name] = value
    return out


@dataclass
class Results:
    root: Path | None
    runs: pd.DataFrame
    episodes: pd.DataFrame
    trials: pd.DataFrame
    notes: tuple[str, ...] = ()  # what the reading did to the data (analysis.replicates), said once
    errors: pd.DataFrame | None = None  # episodes that ended in an error (store.ERROR_REASONS)

    @property
    def evals(self) -> pd.DataFrame:
        return self.runs[self.runs["kind"] == "eval"]

    @property
    def train(self) -> pd.DataFrame:
        return self.runs[self.runs["kind"] == "train"]

    @property
    def empty(self) -> bool:
        return self.runs.empty and self.trials.empty


def run_row(run: store.RunRecord, ev: store.EvalRecord | None, tags: dict[str, Any] | None = None) -> dict[str, Any]:
    """One run as one row; `tags` (harness.results.merged_tags) may hold a tuple where the run is filed
    under several sweeps' cells, which analysis.filters matches by membership."""
    row: dict[str, Any] = {"run_id": run.run_id, "kind": run.kind, "created": run.created}
    row.update(flatten(run.config))
    row.update(flatten(run.tags if tags is None else tags, "tag."))
    row.update(flatten(run.checkpoint, "checkpoint."))
    if ev is not None:
        row.update(benchmark=ev.benchmark, eval_seed=ev.eval_seed, device_slot=ev.device_slot,
                   checkpoint_id=ev.checkpoint_id, complete=ev.complete)
        row.update(flatten(ev.device, "device."))
    return row


def frames(run_rows: list[dict[str, Any]], episode_rows: list[dict[str, Any]],
           trial_rows: list[dict[str, Any]] | None = None, root: Path | None = None) -> Results:
    """Build Results from plain rows (the loader and the test/benchmark fixtures share this)."""
    from analysis.trials import TRIAL_COLUMNS

    runs = pd.DataFrame(run_rows) if run_rows else pd.DataFrame(columns=RUN_COLUMNS)
    for col in RUN_COLUMNS:
        if col not in runs:
            runs[col] = None
    # a checkpoint is ours unless its record says it was released by others (harness.results)
    runs["checkpoint.source"] = runs["checkpoint.source"].fillna("trained") if "checkpoint.source" in runs \
        else "trained"
    episodes = pd.DataFrame(episode_rows, columns=EPISODE_COLUMNS)
    episodes["success"] = episodes["success"].astype(bool)
    # a record written before end reasons existed ended on success or at the step limit
    fallback = np.where(episodes["success"].to_numpy(), "success", "step_limit")
    reason = episodes["end_reason"]
    episodes["end_reason"] = np.where(reason.isna().to_numpy(), fallback, reason.astype(object).to_numpy())
    trials = pd.DataFrame(trial_rows or [], columns=TRIAL_COLUMNS)
    return Results(root=root, runs=runs, episodes=episodes, trials=trials, errors=episodes.iloc[:0])


def load_results(root: str | Path, include_incomplete: bool = False, collapse: bool = True,
                 errors_as_failures: bool = False) -> Results:
    """Every run under `root`. Eval runs whose record says incomplete are left out by default,
    because a half-finished evaluation would bias its run's rate; so are the shard slices of a sharded
    evaluation (BASE-shardKofN), whose merged run is BASE. Eval runs on identical hardware
    are one replicate (analysis.replicates) unless `collapse` is False. Error episodes: `split_errors`."""
    from analysis.trials import read_trials

    root = Path(root)
    run_rows, episode_rows = [], []
    for folder in store.iter_run_dirs(root):
        run = store.read_run(folder)
        if run.kind == "eval" and store.SHARD_RUN.match(run.run_id):
            continue  # a slice of an evaluation: its episodes are in the merged run (or it is not finished)
        ev = store.read_eval(folder) if run.kind == "eval" else None
        if ev is not None and not ev.complete and not include_incomplete:
            continue
        run_rows.append(run_row(run, ev, store.merged_tags(run, folder)))
        if ev is not None and (folder / store.EPISODES_FILE).is_file():
            for ep in store.read_episodes(folder):
                ep = dict(ep)
                ep["run_id"] = run.run_id
                episode_rows.append(ep)
    res = frames(run_rows, episode_rows, read_trials(root), root=root)
    if collapse:
        from analysis.replicates import collapse_replicates

        runs, episodes, note = collapse_replicates(res.runs, res.episodes)
        if note:
            res = Results(root=root, runs=runs, episodes=episodes, trials=res.trials, notes=(note,), errors=res.errors)
    return split_errors(sequential_notes(res), errors_as_failures)


def sequential_notes(res: Results) -> Results:
    """A note per sequential comparison (`thaw eval --compare`) whose arms are among the runs: the
    method, where and why it stopped, and its sequence. A fixed-n interval over episodes that a
    stopping rule chose is not anytime-valid, so the outputs say which interval to read."""
    runs = res.runs
    if "tag.sequential.method" not in runs.columns:
        return res
    notes = []
    arms = runs[runs["tag.sequential.method"].notna()]
    for (a, b), group in arms.groupby(["tag.sequential.a", "tag.sequential.b"], sort=True):
        row = group.iloc[0]
        if "tag.sequential.stopped.reason" not in group.columns or pd.isna(row.get("tag.sequential.stopped.reason")):
            continue
        level = f"{100 * (1 - float(row['tag.sequential.alpha'])):g}%"
        notes.append(
            f"{b} vs {a} was evaluated sequentially ({row['tag.sequential.method']}, {level}): it stopped at round "
            f"{int(row['tag.sequential.stopped.round'])} ({row['tag.sequential.stopped.reason']}) after "
            f"{int(row['tag.sequential.stopped.pairs'])} matched pairs, B - A "
            f"{float(row['tag.sequential.stopped.mean']):+.1f} points, confidence sequence "
            f"[{float(row['tag.sequential.stopped.low']):+.1f}, {float(row['tag.sequential.stopped.high']):+.1f}]; "
            "a fixed-n interval over these runs ignores the stopping rule: read the sequence")
    if not notes:
        return res
    return Results(res.root, res.runs, res.episodes, res.trials, (*res.notes, *notes), res.errors)


def split_errors(res: Results, errors_as_failures: bool = False) -> Results:
    """Episodes that ended in an error leave the success rates (they reached no outcome) and are
    kept in `errors`, with a note saying how many, of which kind, in how many runs; with
    `errors_as_failures` they stay in as failures (what vla-eval counts by default), also noted.
    Either way a run with errors never reads as equal to one without."""
    is_error = res.episodes["end_reason"].isin(store.ERROR_REASONS)
    errors = res.episodes[is_error]
    if errors.empty:
        return Results(res.root, res.runs, res.episodes, res.trials, res.notes, errors)
    kinds = ", ".join(f"{k} {n}" for k, n in errors["end_reason"].value_counts().sort_index().items())
    what = (f"{len(errors)} of {len(res.episodes)} episodes in {errors['run_id'].nunique()} runs ended in an "
            f"error ({kinds})")
    if errors_as_failures:
        note = f"{what}; they count as failures in every success rate (--errors-as-failures)"
        return Results(res.root, res.runs, res.episodes, res.trials, (*res.notes, note), errors)
    note = (f"{what}; success rates are over the {len(res.episodes) - len(errors)} episodes that reached an outcome "
            "(--errors-as-failures counts errors as failures), and paired comparisons drop the errors' pairs")
    return Results(res.root, res.runs, res.episodes[~is_error], res.trials, (*res.notes, note), errors)
