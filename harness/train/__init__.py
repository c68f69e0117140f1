"""Training: the resumable, data-parallel loop of one run."""

from harness.train.loop import TrainingDiverged, TrainJob, train

__all__ = ["TrainJob", "TrainingDiverged", "train"]
