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
  # eval: one job evaluates one checkpoint once (seed x slot); sized by sweeps.resources.eval_budget:
  # LIBERO (4 suites x 10 tasks x 50 episodes, limits 220/280/300/520):
  # 660,000 control steps if every episode runs to its limit,
  # at 5 steps/s per core on 16 cores, x1.25 for policy calls and resets = 172 min;
  # memory: 1 GB per simulator process + 8 GB = 24 GB.
  eval: {cpus: 16, mem_gb: 24, time_min: 172}
