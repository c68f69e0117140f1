"""Tables for people: the plan (cells) and the status (cell x stage), with failures' log paths."""

from __future__ import annotations

from collections import Counter
from typing import Any


def _table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows, strict=True)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*header), fmt.format(*("-" * w for w in widths))]
                     + [fmt.format(*map(str, r)) for r in rows])


def plan_table(spec, cells, graph) -> str:
    rows = [[c.id, c.name, c.cache.id if c.cache else "-", f"{c.get('align.weight'):g}",
             c.get("model.backbone.family"), str(c.get("align.layer")), str(c.get("train.steps")),
             f"{len(c.protocol)} ({'x'.join(map(str, (len(set(s for s, _ in c.protocol)), len(set(d for _, d in c.protocol)))))})"]
            for c in cells]
    hours, sources = _eval_hours(graph)
    if hours:  # evaluations of a paper benchmark: their predicted hours (sweeps.eval_sizing)
        for row, c in zip(rows, cells, strict=True):
            row.append(f"{hours[c.id]:.1f}" if c.id in hours else "-")
    stages = Counter(n.stage for n in graph.nodes.values())
    head = (f"sweep {spec.name} (table {spec.table or '-'}, study {spec.study or '-'}): {len(cells)} cells, "
            f"jobs: " + ", ".join(f"{stages[s]} {s}" for s in ("cache", "train", "eval", "aggregate")))
    header = ["cell", "name", "cache", "lambda", "backbone", "align.layer", "steps", "eval runs (seeds x slots)"]
    if hours:
        header.append("eval h")
        head += ("\neval h: the cell's evaluation runs one after another, every episode at its step limit "
                 "(docs/eval-planning.md):" + "".join(f"\n  {s}" for s in sorted(sources)))
    if spec.dry_run:  # a dry run: which real cell each dry cell stands for
        head += f"\ndry run of {spec.dry_run.get('of')}: shrunk sizes, the paper's shapes"
        header.append("paper cell")
        for row, c in zip(rows, cells, strict=True):
            row.append(spec.dry_run.get("cells", {}).get(c.name, "-"))
    return head + "\n" + _table(header, rows)


def _eval_hours(graph) -> tuple[dict[str, float], set[str]]:
    """{cell: predicted hours of its evaluation jobs}, and what the predictions came from: the plan of each
    job's node (the profile's eval_plan figures) or the worst-case budget."""
    hours: dict[str, float] = {}
    sources: dict[tuple, str] = {}
    for n in graph.nodes.values():
        sizing = n.kwargs.get("sizing") if n.stage == "eval" else None
        if sizing:
            key = (n.kwargs["config"]["data"]["benchmark"], n.slot)
            if key not in sources:
                ev = sizing["eval"]
                how = (f"the plan of its node: eval.workers={ev['workers']}, eval.env_slots={ev['env_slots']}, "
                       f"--max-batch {ev['max_batch']}" if sizing["source"] == "plan" else
                       "the worst-case budget of 5 control steps/s per core (no eval_plan figures in the profile)")
                sources[key] = (f"{key[0]} on {key[1]}: {sizing['predicted_min']:.0f} min a run, time_min "
                                f"{n.resources.get('time_min')}, from {how}")
            for c in n.cells:
                hours[c] = hours.get(c, 0.0) + sizing["predicted_min"] / 60
    return hours, set(sources.values())


def _summary(states: list[str]) -> str:
    if not states:
        return "-"
    c = Counter(states)
    if len(c) == 1:
        s = states[0]
        return s if len(states) == 1 else f"{s} {len(states)}/{len(states)}"
    order = ("done", "running", "pending", "unknown", "failed", "blocked", "cancelled", "not-submitted")
    return ", ".join(f"{c[s]} {s}" for s in order if c[s])


def status_table(manifest: dict[str, Any], states: dict[str, dict[str, Any]]) -> str:
    by_cell: dict[str, dict[str, list[str]]] = {c: {s: [] for s in ("cache", "train", "eval", "aggregate")}
                                                for c in manifest["cells"]}
    for key, node in manifest["nodes"].items():
        for c in node["cells"]:
            by_cell[c][node["stage"]].append(states[key]["state"])
    rows = [[cid, info["name"], *(_summary(by_cell[cid][s]) for s in ("cache", "train", "eval", "aggregate"))]
            for cid, info in manifest["cells"].items()]
    total = Counter(s["state"] for s in states.values())
    lines = [f"sweep {manifest['sweep']} ({manifest['profile']['name']} profile, {manifest['profile']['backend']}): "
             + ", ".join(f"{n} {s}" for s, n in sorted(total.items())),
             _table(["cell", "name", "cache", "train", "eval", "aggregate"], rows)]
    failed = [(k, s) for k, s in states.items() if s["state"] == "failed"]
    for key, s in failed:
        lines.append(f"FAILED {key} (job {s['job_id']}): log {s['log']}")
    if failed:
        lines.append("`thaw sweep retry` resubmits the failed stages and what they block")
    unknown = sum(s["state"] == "unknown" for s in states.values())
    if unknown:
        lines.append(f"{unknown} jobs unknown: neither squeue nor sacct answered; they are not resubmitted "
                     "(ask again once the controller answers)")
    return "\n".join(lines)
