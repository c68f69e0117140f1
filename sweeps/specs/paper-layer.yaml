# Table V: which student layer to align (1/3, 1/2, 2/3, final of the 0.8B student), a quarter of
# the full 30k-step schedule, RoboCasa-GR1, evaluated once on an A100.
name: paper-layer
description: "Aligned student layer at a quarter schedule (7.5k of 30k steps)"
table: V
study: layer
base: paper-qwen35-0.8b
set: {data.benchmark: robocasa-gr1, data.dataset: datasets/robocasa-gr1, train.steps: 7500, align.weight: 0.5}
axes:
  align.layer: ["1/3", "1/2", "2/3", final]
protocol: {seeds: [0], device_slots: [a100]}
teachers:
  cosmos3-nano: {weights: weights/Cosmos3-Nano-reasoner, layer: 24, image_size: 224}
resources:
  cache: {gpus: 4, time_min: 120}
  train: {gpus: 4, cpus: 32, mem_gb: 320, time_min: 720}
  # eval: one job evaluates one checkpoint once (seed x slot) on 16 cores. Its time limit, workers and
  # --max-batch come from the plan of its node (sweeps.eval_sizing: the profile's eval_plan figures for
  # the slot's GPU and the benchmark's scenes, the prediction x the profile's margin); without figures
  # the limit is the worst-case budget (sweeps.resources.eval_budget: every episode at its step limit at
  # 5 control steps/s per core, x1.25: 172 min for LIBERO's 660,000 steps, 90 for RoboCasa-GR1's 345,600).
  # Memory: 1 GB per simulator process + 8 GB = 24 GB. `thaw sweep plan` prints each cell's eval hours.
  eval: {cpus: 16, mem_gb: 24}
