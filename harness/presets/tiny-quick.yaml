description: "The tiny student at smoke-test sizes: what `thaw reproduce --quick` runs, every stage in a few minutes"
base: tiny
data:
  tasks: [lift]
  episodes_per_task: 3
train:
  steps: 8
  lr: 3.0e-4
  checkpoint_every: 4
eval:
  seeds: [0, 1]
  device_slots: [local-a]
  episodes_per_task: 1
  max_steps: 12
reproduce:
  train_seeds: [0]
  corpus_episodes_per_task: 2
  corpus_max_steps: 30
  teacher_steps: 20
  perturbation: camera
