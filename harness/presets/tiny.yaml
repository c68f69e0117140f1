description: "Tiny Qwen3-VL-architecture student (random init, ~1M params) with two 64x64 views; trains on CPU in minutes"
model:
  backbone: {family: qwen3_vl, arch: tiny}
  head: {hidden: 64, layers: 2, heads: 4, chunk: 8, action_dim: 7, state_dim: 9, flow_steps: 4}
  views: [agentview, wrist]
  image_size: 64
align:
  weight: 0.5
  layer: final
  teacher_dim: 32
train:
  steps: 200
  batch_size: 8
  per_device_batch: 8
  lr: 3.0e-4
