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
  # eval: one job evaluates one checkpoint once (seed x slot); sized by sweeps.resources.eval_budget:
  # RoboCasa-GR1 (24 tasks x 20 episodes, limit 720):
  # 345,600 control steps if every episode runs to its limit,
  # at 5 steps/s per core on 16 cores, x1.25 for policy calls and resets = 90 min;
  # memory: 1 GB per simulator process + 8 GB = 24 GB.
  eval: {cpus: 16, mem_gb: 24, time_min: 90}
