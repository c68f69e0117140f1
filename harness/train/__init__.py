"""Training: the resumable, data-parallel loop of one run.

The names below load on first use (harness.lazy), so importing a light submodule (the `thaw train`
verb's parser, harness.train.memory's arithmetic) does not import torch and transformers."""

from harness.lazy import lazy_exports

_EXPORTS = {"TrainJob": "harness.train.loop", "TrainingDiverged": "harness.train.loop", "train": "harness.train.loop"}
__all__ = sorted(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)
