"""A reproduction held against a published one (`thaw reproduce --compare-to DIR`).

What a reader takes from a report is compared, not how long it took: every protocol run's episode
outcomes (runs.csv, row by row), the world model's prediction against copying the present frame, and
the probe of the teachers' features. A run of some of the preset's training seeds is compared with
the published rows of those seeds; the teachers do not depend on the students, so their figures are
compared whatever the seeds, and the student's probe row only where both runs probed the same seed.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from harness import kernels
from harness.errors import ThawError
from harness.io import read_json_file

RUNS_CSV = "runs.csv"  # every protocol run's episode outcomes, beside the report
RUN_COLUMNS = ("arm", "train_seed", "eval_seed", "device_slot", "perturbation", "task", "episodes", "successes",
               "outcomes")
KEY = RUN_COLUMNS[:6]  # one protocol run of one task
_TITLE = re.compile(r"^# THAW reproduction \((?P<preset>[\w-]+)\)$", re.M)
_KERNELS = re.compile(r"^Environment: .*?torch's CPU kernels: (?P<isa>[^;)]+)", re.M)
_WORLD_MODEL = re.compile(r"^On \d+ held-out corpus frames the world model predicts[^\n]*$", re.M)


def read_runs(path: Path) -> Any:
    """runs.csv as strings, each row's counts checked against its outcomes; refused in one line if not."""
    import pandas as pd

    if not path.is_file():
        raise ThawError(f"'{path}' does not exist: a reproduction's report keeps every protocol run's outcomes "
                        f"there (`thaw reproduce --publish DIR` copies it)")
    try:
        runs = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ThawError(f"'{path}' is not a CSV table ({str(exc).splitlines()[0]}); it is damaged: "
                        "publish the reproduction again") from None
    missing = [c for c in RUN_COLUMNS if c not in runs.columns]
    if missing:
        raise ThawError(f"'{path}' lacks the column(s) {', '.join(missing)}; a runs table has {', '.join(RUN_COLUMNS)}")
    for i, row in enumerate(runs.itertuples(index=False), start=2):  # line 1 is the header
        r = row._asdict()
        ok = (r["episodes"].isdigit() and r["successes"].isdigit() and re.fullmatch(r"[x.]*", r["outcomes"])
              and len(r["outcomes"]) == int(r["episodes"]) and r["outcomes"].count("x") == int(r["successes"])
              and r["train_seed"].isdigit() and r["eval_seed"].isdigit())
        if not ok:
            raise ThawError(f"'{path}' line {i}: {r['episodes']!r} episodes and {r['successes']!r} successes do not "
                            f"match its outcomes {r['outcomes']!r} (one 'x' per success, '.' per failure) or its "
                            "seeds are not whole numbers; the table is damaged: publish the reproduction again")
    twice = runs.duplicated(list(KEY))
    if twice.any():
        first = runs[twice].iloc[0]
        raise ThawError(f"'{path}' holds the run {', '.join(f'{k}={first[k]}' for k in KEY)} twice; "
                        "the table is damaged: publish the reproduction again")
    return runs[list(RUN_COLUMNS)]


def published_preset(folder: Path) -> str | None:
    """The preset a published report names in its title, None where it names none."""
    report = folder / "report.md"
    match = _TITLE.search(report.read_text()) if report.is_file() else None
    return match.group("preset") if match else None


def check_comparable(preset: str, folder: Path) -> None:
    """Refuse, before anything runs, a folder that is not a published reproduction of `preset`."""
    folder = Path(folder)
    read_runs(folder / RUNS_CSV)
    named = published_preset(folder)
    if named is None:
        raise ThawError(f"'{folder / 'report.md'}' names no preset in its title ('# THAW reproduction (NAME)'); "
                        "compare with a folder `thaw reproduce --publish` wrote")
    if named != preset:
        raise ThawError(f"'{folder}' is a reproduction of preset '{named}', not '{preset}': compare it with "
                        f"`thaw reproduce --preset {named} --compare-to {folder}`")


def report_kernels(folder: Path) -> str | None:
    """The instruction set of torch's CPU kernels a report's Environment line names (None: unrecorded)."""
    report = Path(folder) / "report.md"
    match = _KERNELS.search(report.read_text()) if report.is_file() else None
    return match.group("isa").strip() if match else None


def kernels_here() -> str:
    import torch

    return torch.backends.cpu.get_cpu_capability()


def kernel_advice(published: str | None, here: str, environ: dict[str, str]) -> str | None:
    """One line before a comparison whose runs will differ for the CPU's sake, not the recipe's: the
    published report ran other kernels (floating-point sums that round differently), and what limits
    this machine to the published ones where it can. None where nothing is to be said."""
    limit = kernels.limit_assignments(published) if published in kernels.LIMITS else None
    if published is None or published == "unrecorded":
        return None
    if published == here:
        if "ATEN_CPU_CAPABILITY" in environ and limit and not all(
                k in environ for k in ("MKL_ENABLE_INSTRUCTIONS", "ONEDNN_MAX_CPU_ISA")):
            return (f"note: ATEN_CPU_CAPABILITY limits torch's own kernels only; matrix products go through MKL "
                    f"and oneDNN, which choose their own: set all of {limit} to run the published report's kernels")
        return None
    line = (f"note: the published report ran torch's CPU kernels {published} and this machine runs {here}: "
            "floating-point sums round differently, so its runs and the world model's figures will differ from "
            "the published ones for that reason alone")
    if limit and kernels.ISA_ORDER.get(here, -1) > kernels.ISA_ORDER[published]:
        return line + f"; to run the published kernels here, set {limit} (e.g. `{limit} thaw reproduce ...`)"
    if kernels.ISA_ORDER.get(here, 99) < kernels.ISA_ORDER.get(published, -1):
        return line + "; this CPU cannot run them"
    return line  # kernels of another architecture, or a limit not measured here


def compare_runs(got: Any, published: Any) -> list[str]:
    """One line per run that differs: outcomes unlike the published ones, a run the published rows of
    these training seeds lack, or one of theirs not run here. [] when they agree row for row."""
    import pandas as pd

    want = published[published["train_seed"].isin(set(got["train_seed"]))]
    both = pd.merge(got, want, on=list(KEY), how="outer", suffixes=("_here", "_published"), indicator=True,
                    sort=True)
    lines = []
    for _, row in both.iterrows():
        run = ", ".join(f"{k} {row[k]}" for k in KEY)
        if row["_merge"] == "left_only":
            lines.append(f"{run}: run here, not in the published runs")
        elif row["_merge"] == "right_only":
            lines.append(f"{run}: published, not run here")
        elif row["outcomes_here"] != row["outcomes_published"]:
            lines.append(f"{run}: {row['successes_here']}/{row['episodes_here']} here ({row['outcomes_here']}), "
                         f"{row['successes_published']}/{row['episodes_published']} published "
                         f"({row['outcomes_published']})")
    return lines


def teacher_figures(folder: Path) -> dict[str, str]:
    """{figure: as the report states it}: the world model against copying the present, and each probe
    score (RMSE to 0.1 mm, R^2 to 0.01) of probe.json."""
    figures: dict[str, str] = {}
    report = folder / "report.md"
    match = _WORLD_MODEL.search(report.read_text()) if report.is_file() else None
    if match:
        figures["world model"] = match.group(0)
    probe_file = folder / "probe.json"
    if probe_file.is_file():
        probe = read_json_file(probe_file, "probe result")
        scores = probe.get("scores") if isinstance(probe, dict) else None
        if not isinstance(scores, dict) or not all(
                isinstance(v, dict) and isinstance(v.get("rmse_mm"), (int, float))
                and (v.get("r2") is None or isinstance(v.get("r2"), (int, float))) for v in scores.values()):
            raise ThawError(f"probe result '{probe_file}' has no scores {{name: {{rmse_mm, r2}}}}; it is damaged: "
                            "publish the reproduction again")
        for name, v in scores.items():
            r2 = "R^2 -" if v["r2"] is None else f"R^2 {v['r2']:.2f}"
            figures[f"probe: {name}"] = f"{v['rmse_mm']:.1f} mm, {r2}"
    return figures


def compare_figures(got: dict[str, str], published: dict[str, str]) -> list[str]:
    """One line per figure that differs; a student's probe row is compared only where both have it
    (its training seed is the lowest each run trained)."""
    lines = []
    for name in sorted(set(got) | set(published)):
        if name not in got or name not in published:
            if "student" not in name:
                lines.append(f"{name}: {'published' if name in published else 'here'} only")
        elif got[name] != published[name]:
            lines.append(f"{name}: here {got[name]!r}, published {published[name]!r}")
    return lines


def compare_reports(here: Path, published: Path) -> tuple[list[str], int]:
    """(differences, runs compared) between a finished report folder and a published one."""
    got, want = read_runs(here / RUNS_CSV), read_runs(published / RUNS_CSV)
    lines = compare_runs(got, want) + compare_figures(teacher_figures(here), teacher_figures(published))
    ran, made = report_kernels(here), report_kernels(published)
    if lines and ran != made:  # the likeliest cause first, before the runs it moved
        lines.insert(0, f"environment: torch's CPU kernels {ran or 'unrecorded'} here, {made or 'unrecorded'} "
                        "published (the reports' Environment lines): kernels that round differently move every figure")
    return lines, len(got)


def describe(differences: list[str], runs: int, published: Path, limit: int = 20) -> list[str]:
    """What `--compare-to` prints: one line when the runs agree, else the differences (the first `limit`)."""
    if not differences:
        return [f"compared with {published}: all {runs} protocol runs' episode outcomes and the teachers' "
                "figures are the same"]
    shown = [f"compared with {published}: {len(differences)} difference(s):", *(f"  {d}" for d in differences[:limit])]
    if len(differences) > limit:
        shown.append(f"  ... and {len(differences) - limit} more")
    return shown
