"""Samplers and pruners of a search spec, built the same way by the driver and by every trial.

The pruner is not stored with a study: a trial process that loads the study must be given it
again, or Optuna falls back to its default (median) pruner.
"""

from __future__ import annotations

from sweeps.search.spec import SearchSpec


def sampler(spec: SearchSpec):
    import optuna

    if spec.sampler == "grid":
        return optuna.samplers.GridSampler(spec.grid(), seed=spec.seed)
    if spec.sampler == "random":
        return optuna.samplers.RandomSampler(seed=spec.seed)
    return optuna.samplers.TPESampler(seed=spec.seed, n_startup_trials=min(4, spec.trials))


def pruner(spec: SearchSpec):
    import optuna

    if spec.pruner == "none":
        return optuna.pruners.NopPruner()
    return optuna.pruners.MedianPruner(n_startup_trials=2, n_warmup_steps=0)
