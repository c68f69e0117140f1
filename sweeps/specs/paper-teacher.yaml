# Table VI: the teacher (Cosmos3-Nano, Fast-WAM, V-JEPA2-AC) on LIBERO, distilled 0.8B student,
# four-run protocol. The Cosmos3-Nano cell is the same config as paper-main's distilled LIBERO
# cell, so it has the same cell id and its runs serve both tables.
name: paper-teacher
description: "Teacher ablation on LIBERO: Cosmos3-Nano vs Fast-WAM vs V-JEPA2-AC"
table: VI
study: teacher
base: paper-qwen35-0.8b
set: {data.benchmark: libero, data.dataset: datasets/libero, align.weight: 0.5}
axes:
  teacher:
    align.teacher: [cosmos3-nano, fast-wam, vjepa2-ac]
    align.teacher_dim: [4096, 3072, 1024]
    labels: [cosmos3-nano, fast-wam, vjepa2-ac]
protocol: {seeds: [0, 1], device_slots: [a100, rtx5090]}
teachers:
  cosmos3-nano: {weights: weights/Cosmos3-Nano-reasoner, layer: 24, image_size: 224}
  fast-wam: {weights: weights/Fast-WAM, layer: 15, image_size: 224}
  vjepa2-ac: {weights: weights/vjepa2-ac-libero, image_size: 256, clip_frames: 1}
resources:
  cache: {gpus: 4, time_min: 240}
  train: {gpus: 4, cpus: 32, mem_gb: 320, time_min: 2880}
  # eval: one job evaluates one checkpoint once (seed x slot) on 16 cores. Its time limit, workers and
  # --max-batch come from the plan of its node (sweeps.eval_sizing: the profile's eval_plan figures for
  # the slot's GPU and the benchmark's scenes, the prediction x the profile's margin); without figures
  # the limit is the worst-case budget (sweeps.resources.eval_budget: every episode at its step limit at
  # 5 control steps/s per core, x1.25: 172 min for LIBERO's 660,000 steps, 90 for RoboCasa-GR1's 345,600).
  # Memory: 1 GB per simulator process + 8 GB = 24 GB. `thaw sweep plan` prints each cell's eval hours.
  eval: {cpus: 16, mem_gb: 24}
