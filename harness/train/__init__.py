"""Training: the resumable, data-parallel loop of one run.

The names below load on first use (PEP 562), so importing a light submodule (the `thaw train`
verb's parser, harness.train.memory's arithmetic) does not import torch and transformers."""

from importlib import import_module

_EXPORTS = {"TrainJob": "harness.train.loop", "TrainingDiverged": "harness.train.loop", "train": "harness.train.loop"}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'harness.train' has no attribute '{name}'")
