description: "Paper main student: Qwen3.5-VL 0.8B + GR00T head, weights from a local folder (Tables II-IV)"
model:
  backbone:
    family: qwen3_5
    arch: qwen3_5_0p8b
    weights: weights/Qwen3.5-0.8B
    dtype: bfloat16
  head: {hidden: 1024, layers: 16, heads: 16, chunk: 16, action_dim: 7, state_dim: 8, flow_steps: 4}
  views: [agentview, wrist]
  image_size: 224
align:
  weight: 0.5
  layer: final
  teacher: cosmos3-nano
  teacher_dim: 4096
train:
  steps: 30000
  batch_size: 256
  per_device_batch: 16
  lr: 1.0e-4
  warmup_steps: 1000
  min_lr_ratio: 0.05
  precision: bf16
  checkpoint_every: 1000
