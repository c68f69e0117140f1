# Table IV: student scale and backbone family on RoboCasa-GR1, w/o and with the alignment term.
# Evaluated once on an A100 (the paper's single-run ablation protocol). One teacher cache serves
# all three distilled students: the teacher sees 224 px frames whatever the student's input size.
name: paper-students
description: "Student scale x backbone (Qwen3.5-0.8B, InternVL-1B, Qwen3-VL-4B) x align on/off"
table: IV
study: students
base: paper-qwen35-0.8b
set: {data.benchmark: robocasa-gr1, data.dataset: datasets/robocasa-gr1}
axes:
  student:
    preset: [paper-qwen35-0.8b, paper-internvl-1b, paper-qwen3vl-4b]
    labels: [qwen35-0.8b, internvl-1b, qwen3vl-4b]
  align.weight: [0.0, 0.5]
protocol: {seeds: [0], device_slots: [a100]}
teachers:
  cosmos3-nano: {weights: weights/Cosmos3-Nano-reasoner, layer: 24, image_size: 224}
resources:
  cache: {gpus: 4, time_min: 120}
  train: {gpus: 4, cpus: 32, mem_gb: 320, time_min: 4320}
  # eval: one job evaluates one checkpoint once (seed x slot) on 16 cores. Its time limit, workers and
  # --max-batch come from the plan of its node (sweeps.eval_sizing: the profile's eval_plan figures for
  # the slot's GPU and the benchmark's scenes, the prediction x the profile's margin); without figures
  # the limit is the worst-case budget (sweeps.resources.eval_budget: every episode at its step limit at
  # 5 control steps/s per core, x1.25: 172 min for LIBERO's 660,000 steps, 90 for RoboCasa-GR1's 345,600).
  # Memory: 1 GB per simulator process + 8 GB = 24 GB. `thaw sweep plan` prints each cell's eval hours.
  eval: {cpus: 16, mem_gb: 24}
