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
  # eval: one job evaluates one checkpoint once (seed x slot); sized by sweeps.resources.eval_budget:
  # LIBERO (4 suites x 10 tasks x 50 episodes, limits 220/280/300/520), the longer of its two
  # benchmarks: 660,000 control steps if every episode runs to its limit,
  # at 5 steps/s per core on 16 cores, x1.25 for policy calls and resets = 172 min;
  # memory: 1 GB per simulator process + 8 GB = 24 GB.
  eval: {cpus: 16, mem_gb: 24, time_min: 172}
