"""`thaw search report`: the best trial, every trial, parameter importances, optimization history."""

from __future__ import annotations

import json
from pathlib import Path

from harness.errors import ThawError
from sweeps.search.driver import MANIFEST
from sweeps.search.storage import open_storage, tool_commands


class _quiet:
    """Silence optuna's 'experimental feature' warning for the matplotlib plots."""

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("ignore")

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)


def load_study(root: Path):
    import json

    import optuna

    manifest = root / MANIFEST
    if not manifest.is_file():
        raise ThawError(f"'{root}' holds no search (no {MANIFEST}); run `thaw search SPEC` first")
    m = json.loads(manifest.read_text())
    return optuna.load_study(study_name=m["study"], storage=open_storage(m["storage"], m.get("storage_class")))


def report(root: str | Path, figure: bool = True) -> str:
    import optuna
    from optuna.trial import TrialState

    root = Path(root)
    study = load_study(root)
    trials = study.get_trials(deepcopy=False)
    done = [t for t in trials if t.state == TrialState.COMPLETE]
    lines = [f"study {study.study_name}: {len(trials)} trials "
             + ", ".join(f"{sum(t.state == s for t in trials)} {s.name.lower()}" for s in TrialState
                         if any(t.state == s for t in trials)),
             f"objective: {study.direction.name.lower()} (storage in {root})", ""]
    keys = sorted({k for t in trials for k in t.params})
    header = f"{'trial':>5}  {'state':<9} {'value':>10} {'last step':>9}  " + "  ".join(keys)
    lines.append(header)
    for t in trials:
        value = f"{t.value:.5f}" if t.value is not None else "--"
        last = max(t.intermediate_values) if t.intermediate_values else "--"
        params = "  ".join(f"{t.params.get(k)!s:>{len(k)}}" for k in keys)
        lines.append(f"{t.number:>5}  {t.state.name.lower():<9} {value:>10} {last!s:>9}  {params}")
    if done:
        best = study.best_trial
        lines += ["", f"best trial {best.number}: value {best.value:.5f}, params {best.params}",
                  f"  run folder: {root / 'trials' / f'trial-{best.number:04d}'}"]
    if len(done) >= 2 and len(keys) >= 1:
        try:
            imp = optuna.importance.get_param_importances(study)
            lines += ["", "parameter importances (fANOVA): "
                      + ", ".join(f"{k} {v:.2f}" for k, v in imp.items())]
        except (RuntimeError, ValueError) as exc:  # e.g. every completed trial had the same params
            lines += ["", f"parameter importances: not computable ({exc})"]
    if figure and done:
        lines += ["", f"optimization history: {history_figure(study, root / 'history.png')}"]
    m = json.loads((root / MANIFEST).read_text())
    lines += ["", "open the study in Optuna's own tools:",
              *(f"  {c}" for c in tool_commands(m["study"], m["storage"], m.get("storage_class")))]
    return "\n".join(lines) + "\n"


def history_figure(study, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna

    from harness.io import atomic_write

    with _quiet():
        ax = optuna.visualization.matplotlib.plot_optimization_history(study)
    fig = ax.figure
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight"))
    plt.close(fig)
    return path
