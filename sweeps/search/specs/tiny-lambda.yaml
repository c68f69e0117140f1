name: tiny-lambda
description: "Tiny student: learning rate, warm-up and action-head width against held-out action error (lambda=0, no cache needed)"
preset: tiny
overrides:
  - align.weight=0
  - train.steps=40
  - train.val_fraction=0.25
  - train.val_every=10
  - train.checkpoint_every=20
  - track.wandb=disabled
space:
  train.lr: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}
  train.warmup_steps: {type: int, low: 0, high: 10}
  model.head.hidden: {type: categorical, choices: [32, 64]}
objective: {metric: val_action_mse, direction: minimize}
trials: 8
workers: 2
sampler: tpe
pruner: median
