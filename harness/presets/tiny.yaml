description: "Tiny Qwen3-VL-architecture student (random init, ~1M params) with two 64x64 views; the miniature `thaw reproduce` runs (docs/miniature.md)"
# Every size `thaw reproduce` runs is here, so `thaw config --preset tiny` shows the whole miniature:
# the student (model, train), its demonstrations (data), the evaluation protocol (eval) and what is
# run around the students (reproduce: training seeds, the teachers' play corpus and training).
model:
  backbone: {family: qwen3_vl, arch: tiny}
  head: {hidden: 64, layers: 2, heads: 4, chunk: 16, action_dim: 7, state_dim: 9, flow_steps: 4}  # 16 predicted, 8 executed (eval.replan_every)
  views: [agentview, wrist]
  image_size: 64
align:
  weight: 0.5
  layer: final
  teacher_dim: 32
data:
  tasks: [lift, stack, can-to-bin]
  episodes_per_task: 24  # the student's scripted demonstrations of each task (docs/miniature.md: what each lever bought)
train:
  steps: 5400  # 1,800 left the student fitting its own demonstrations loosely, can-to-bin at 0/8 (docs/miniature.md)
  batch_size: 8
  per_device_batch: 8
  lr: 1.0e-3
  checkpoint_every: 1800
eval:
  seeds: [0, 1]
  device_slots: [local-a]  # two slots on one machine are one replicate (analysis.replicates)
  episodes_per_task: 16  # 96 matched episodes per task and arm: a projected 8-point half-width (docs/miniature.md)
  replan_every: 8
reproduce:
  train_seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]  # the method CI resamples them: half-width 20.3 with 3, 10.0 with 8; 13 for an 80% chance of 8 points (docs/miniature.md)
  corpus_episodes_per_task: 12  # 6 held the world model at 0.66x copying the present (docs/miniature.md)
  corpus_max_steps: 240
  corpus_seed: 1
  teacher_steps: 1000  # past a few hundred steps the teacher memorises its corpus; more data is the lever
  teacher_horizon: 4
  teacher_warp: true  # the world model moves the present frame's pixels along a predicted flow
  teacher_seed: 0
  perturbation: null
