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
  # eval: one job evaluates one checkpoint once (seed x slot) on 16 cores. Its time limit, workers and
  # --max-batch come from the plan of its node (sweeps.eval_sizing: the profile's eval_plan figures for
  # the slot's GPU and the benchmark's scenes, the prediction x the profile's margin); without figures
  # the limit is the worst-case budget (sweeps.resources.eval_budget: every episode at its step limit at
  # 5 control steps/s per core, x1.25: 172 min for LIBERO's 660,000 steps, 90 for RoboCasa-GR1's 345,600).
  # Memory: 1 GB per simulator process + 8 GB = 24 GB. `thaw sweep plan` prints each cell's eval hours.
  eval: {cpus: 16, mem_gb: 24}
