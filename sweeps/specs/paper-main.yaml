# Tables I (LIBERO) and II (RoboCasa-GR1): the 0.8B student with and without the alignment term,
# each checkpoint evaluated 4 times (2 eval seeds x 2 GPU types).
name: paper-main
description: "Main comparison: 0.8B Qwen3.5 student, distilled vs not, LIBERO and RoboCasa-GR1"
table: I+II
study: main
base: paper-qwen35-0.8b
axes:
  benchmark:
    data.benchmark: [libero, robocasa-gr1]
    data.dataset: [datasets/libero, datasets/robocasa-gr1]
    labels: [libero, gr1]
  align.weight: [0.0, 0.5]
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
