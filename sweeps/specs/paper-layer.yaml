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
  # eval: one job evaluates one checkpoint once (seed x slot); sized by sweeps.resources.eval_budget:
  # RoboCasa-GR1 (24 tasks x 20 episodes, limit 720):
  # 345,600 control steps if every episode runs to its limit,
  # at 5 steps/s per core on 16 cores, x1.25 for policy calls and resets = 90 min;
  # memory: 1 GB per simulator process + 8 GB = 24 GB.
  eval: {cpus: 16, mem_gb: 24, time_min: 90}
