"""A one-page report of a recipe run: what was measured, with CIs, and whether it resolves the question.

The content is built once as blocks (headings, paragraphs, tables, figures) and rendered twice:
Markdown with the figures linked beside it, and a standalone HTML file with the figures
embedded, so the HTML can be mailed or archived on its own.
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from analysis import stats
from analysis.aggregate import run_scores, summarize, task_rates
from analysis.filters import mask
from analysis.load import Results
from harness.errors import ThawError
from harness.io import atomic_write_text


@dataclass(frozen=True)
class Group:
    """A named set of evaluation runs (e.g. "baseline": align.weight=0), selected by filters."""

    label: str
    filters: tuple[str, ...]


@dataclass
class Report:
    title: str
    blocks: list[tuple[str, object]] = field(default_factory=list)

    def heading(self, text: str) -> None:
        self.blocks.append(("h2", text))

    def text(self, text: str) -> None:
        self.blocks.append(("p", text))

    def table(self, frame: pd.DataFrame) -> None:
        self.blocks.append(("table", frame))

    def figure(self, path: Path, caption: str) -> None:
        self.blocks.append(("figure", (Path(path), caption)))

    def markdown(self, base: Path) -> str:
        out = [f"# {self.title}", ""]
        for kind, body in self.blocks:
            if kind == "h2":
                out += [f"## {body}", ""]
            elif kind == "p":
                out += [str(body), ""]
            elif kind == "table":
                out += [_md_table(body), ""]
            else:
                path, caption = body
                rel = path.relative_to(base) if path.is_relative_to(base) else path
                out += [f"![{caption}]({rel.as_posix()})", "", f"*{caption}*", ""]
        return "\n".join(out)

    def html(self) -> str:
        parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(self.title)}</title>",
                 "<style>body{font-family:sans-serif;max-width:60em;margin:2em auto;line-height:1.4}"
                 "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:.2em .6em;text-align:right}"
                 "th{background:#eee}img{max-width:100%}figcaption{font-style:italic}</style></head><body>",
                 f"<h1>{html.escape(self.title)}</h1>"]
        for kind, body in self.blocks:
            if kind == "h2":
                parts.append(f"<h2>{html.escape(str(body))}</h2>")
            elif kind == "p":
                parts.append(f"<p>{html.escape(str(body))}</p>")
            elif kind == "table":
                parts.append(body.to_html(index=False, border=0, na_rep="--"))
            else:
                path, caption = body
                data = base64.b64encode(path.read_bytes()).decode() if path.is_file() else ""
                parts.append(f"<figure><img alt='{html.escape(caption)}' src='data:image/png;base64,{data}'>"
                             f"<figcaption>{html.escape(caption)}</figcaption></figure>")
        parts.append("</body></html>")
        return "\n".join(parts)

    def write(self, out_dir: str | Path, stem: str = "report") -> tuple[Path, Path]:
        out_dir = Path(out_dir)
        md = atomic_write_text(out_dir / f"{stem}.md", self.markdown(out_dir))
        page = atomic_write_text(out_dir / f"{stem}.html", self.html())
        return md, page


def _md_table(frame: pd.DataFrame) -> str:
    cols = list(frame.columns)
    rows = [" | ".join(str(c) for c in cols), " | ".join("---" for _ in cols)]
    for rec in frame.itertuples(index=False):
        rows.append(" | ".join("--" if pd.isna(v) else str(v) for v in rec))
    return "\n".join(f"| {r} |" for r in rows)


def _fmt(s) -> str:
    if s.mean is None:
        return "--"
    return f"{s.mean:.1f} ± {s.std:.1f}" if s.std is not None else f"{s.mean:.1f} (one run)"


def _errors(res: Results, evals: pd.DataFrame) -> int:
    """Episodes of these runs that ended in an error (out of the success rates unless counted as failures)."""
    errors = res.errors if res.errors is not None else res.episodes.iloc[:0]
    return int(errors["run_id"].isin(evals["run_id"]).sum())


def select(res: Results, group: Group) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(eval runs, their episodes) of one group."""
    evals = res.evals[mask(res.evals, list(group.filters), what=f"group '{group.label}'")]
    return evals, res.episodes[res.episodes["run_id"].isin(evals["run_id"])]


def _paired_frame(evals: pd.DataFrame, episodes: pd.DataFrame) -> pd.DataFrame:
    """Episodes keyed so runs pair across groups: `train_seed` beside the eval seed and slot."""
    cols = [c for c in ("run_id", "train.seed", "eval_seed", "device_slot") if c in evals.columns]
    ep = episodes.drop(columns=[c for c in ("eval_seed", "device_slot") if c in episodes.columns]).merge(
        evals[cols], on="run_id")
    ep["train_seed"] = ep["train.seed"].astype(str) if "train.seed" in ep else "0"
    return ep


def _checkpoints_frame(ep: pd.DataFrame) -> pd.DataFrame:
    # episode-only pairing: the training seed joins the eval seed, so seed s of A meets seed s of B
    return ep.assign(eval_seed=ep["train_seed"] + "/" + ep["eval_seed"].astype(str))


def comparison(res: Results, base: Group, other: Group, confidence: float = 0.95) -> dict:
    """Paired CI of `other - base`, and what gain this many episodes could resolve.

    With two or more training seeds shared by both groups the verdict follows the method interval
    (training seeds, then matched episodes: stats.method_bootstrap), and the episode-only interval
    is stated beside it as being about these checkpoints; with one seed only the latter exists."""
    ea, pa = select(res, base)
    eb, pb = select(res, other)
    if pa.empty or pb.empty:
        return {"label": other.label, "resolved": None, "text": f"{other.label}: no episodes to compare"}
    fa, fb = _paired_frame(ea, pa), _paired_frame(eb, pb)
    ck = stats.paired_bootstrap(_checkpoints_frame(fa), _checkpoints_frame(fb), confidence=confidence)
    seeds = set(fa["train_seed"]) & set(fb["train_seed"])
    d = stats.method_bootstrap(fa, fb, confidence=confidence) if len(seeds) >= 2 else ck
    per_seed = stats.seed_differences(fa, fb) if len(seeds) >= 2 else []
    within = stats.episode_variance(fa, fb) if len(seeds) >= 2 else 0.0
    p = float(pa["success"].mean())
    resolvable = stats.smallest_gain_episodes(min(max(p, 0.01), 0.99), d.episodes)  # points, NaN if none
    resolved = d.low > 0 or d.high < 0
    verdict = ("resolved: " + ("better" if d.low > 0 else "worse") if resolved else
               "not resolved: the interval includes 0")
    pct = int(confidence * 100)
    if d.seeds > 1:
        interval = (f"{pct}% method CI [{d.low:+.1f}, {d.high:+.1f}] over {d.seeds} training seeds (resampled, then "
                    f"matched episodes within them); for these checkpoints alone the paired CI is "
                    f"[{ck.low:+.1f}, {ck.high:+.1f}]")
    else:
        interval = (f"{pct}% paired bootstrap CI [{d.low:+.1f}, {d.high:+.1f}] (these checkpoints: one training "
                    "seed, so nothing about retraining)")
    text = (f"{other.label} − {base.label}: {d.diff:+.1f} points, {interval}; {d.episodes} matched episodes from "
            f"{d.scenes} distinct scenes in {d.pairs} runs and {d.tasks} tasks; {verdict}. " + (
                f"With this many episodes the smallest gain a two-proportion test resolves at 80% power is "
                f"about {resolvable:.1f} points." if resolvable == resolvable else
                "At this base rate no gain is resolvable with this many episodes."))
    return {"label": other.label, "diff": d.diff, "low": d.low, "high": d.high, "half_width": (d.high - d.low) / 2,
            "episodes": d.episodes, "scenes": d.scenes, "seeds": d.seeds, "tasks": d.tasks, "level": d.level,
            "checkpoints": (ck.low, ck.high), "resolvable": resolvable, "resolved": resolved, "text": text,
            "seed_diffs": per_seed, "episode_var": within}


def recipe_report(res: Results, groups: list[Group], title: str, stage_times: list[tuple[str, float]] = (),
                  figures: list[tuple[Path, str]] = (), notes: list[str] = (),
                  compare: list[tuple[str, str]] = (), summary: list[str] = ()) -> Report:
    """Success per group (mean ± std over protocol runs, n, ddof), per-task rates, paired CIs.

    `compare` lists (group, reference group) labels; by default every group against the first.
    `summary`: plain statements of what the run resolved, shown first under their own heading.
    """
    rep = Report(title)
    for note in notes:
        rep.text(note)
    if summary:
        rep.heading("What this run resolved")
        for line in summary:
            rep.text(line)
    if stage_times:
        rep.heading("Stages")
        rep.table(pd.DataFrame([{"stage": s, "seconds": f"{t:.1f}"} for s, t in stage_times]
                               + [{"stage": "total", "seconds": f"{sum(t for _, t in stage_times):.1f}"}]))
    rep.heading("Success rate")
    rows, per_task = [], []
    for g in groups:
        evals, episodes = select(res, g)
        s = summarize(run_scores(episodes, evals)["avg"]) if not evals.empty else summarize([])
        rows.append({"policy": g.label, "SR % (mean ± std)": _fmt(s), "runs (n)": s.n, "ddof": s.ddof,
                     "episodes": len(episodes), "scenes": stats.scenes(episodes), "errors": _errors(res, evals)})
        if not episodes.empty:
            rates = task_rates(episodes).groupby("task")["rate"].mean()
            per_task.append(rates.rename(g.label))
    rep.table(pd.DataFrame(rows))
    rep.text("Each run's score is the mean of its per-task success rates; mean and sample standard deviation "
             "(ddof=1) are over the protocol's runs (training seeds × evaluation seeds × device slots). Scenes are "
             "the distinct initial states (task, episode) the episodes were played from: every eval seed and "
             "device replays the same ones.")
    for note in res.notes:  # e.g. device slots on identical hardware counted once, error episodes
        rep.text(f"{'Errors' if ' ended in an error ' in note else 'Replication'}: {note}.")
    if per_task:
        rep.heading("Per-task success (%)")
        table = pd.concat(per_task, axis=1).round(1).reset_index()
        rep.table(table)
    by_label = {g.label: g for g in groups}
    pairs = list(compare) or [(g.label, groups[0].label) for g in groups[1:]]
    for other, ref in pairs:
        if other not in by_label or ref not in by_label:
            raise ThawError(f"compare '{other}' against '{ref}': both must be group labels ({', '.join(by_label)})")
    if pairs:
        rep.heading("Does the evidence resolve the difference?")
        for other, ref in pairs:
            rep.text(comparison(res, by_label[ref], by_label[other])["text"])
    if figures:
        rep.heading("Figures")
        for path, caption in figures:
            rep.figure(path, caption)
    return rep
