# The lambda axis: the paper fixes lambda_align = 0.5 everywhere; this sweep brackets it
# (0 is the undistilled control) on RoboCasa-GR1 under the four-run protocol.
name: paper-lambda
description: "Alignment weight lambda in {0, 0.1, 0.25, 0.5, 1, 2}, 0.8B student, RoboCasa-GR1"
table: lambda
study: lambda
base: paper-qwen35-0.8b
set: {data.benchmark: robocasa-gr1, data.dataset: datasets/robocasa-gr1}
axes:
  align.weight: [0.0, 0.1, 0.25, 0.5, 1.0, 2.0]
protocol: {seeds: [0, 1], device_slots: [a100, rtx5090]}
teachers:
  cosmos3-nano: {weights: weights/Cosmos3-Nano-reasoner, layer: 24, image_size: 224}
resources:
  cache: {gpus: 4, time_min: 120}
  train: {gpus: 4, cpus: 32, mem_gb: 320, time_min: 2880}
  # eval: one job evaluates one checkpoint once (seed x slot); sized by sweeps.resources.eval_budget:
  # RoboCasa-GR1 (24 tasks x 20 episodes, limit 720):
  # 345,600 control steps if every episode runs to its limit,
  # at 5 steps/s per core on 16 cores, x1.25 for policy calls and resets = 90 min;
  # memory: 1 GB per simulator process + 8 GB = 24 GB.
  eval: {cpus: 16, mem_gb: 24, time_min: 90}
