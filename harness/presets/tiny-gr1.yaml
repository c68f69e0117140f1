description: "Tiny Qwen3-VL-architecture student for the gr1-tabletop suite: one 64x64 ego view, 36-D state, 24-D action"
model:
  backbone: {family: qwen3_vl, arch: tiny}
  head: {hidden: 64, layers: 2, heads: 4, chunk: 8, flow_steps: 4}  # views and sizes: data.benchmark
  image_size: 64
data:
  benchmark: gr1-tabletop
  episodes_per_task: 20
align:
  weight: 0.5
  layer: final
  teacher_dim: 32
train:
  steps: 200
  batch_size: 8
  per_device_batch: 8
  lr: 3.0e-4
