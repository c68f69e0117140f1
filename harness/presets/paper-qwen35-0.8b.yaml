description: "Paper main student: Qwen3.5-VL 0.8B + GR00T head on LIBERO, weights from a local folder (Tables I, II, IV-VI)"
model:
  backbone:
    family: qwen3_5
    arch: qwen3_5_0p8b
    weights: weights/Qwen3.5-0.8B
    dtype: bfloat16
  # views and state/action sizes come from data.benchmark (harness.benchmarks)
  head: {hidden: 1024, layers: 16, heads: 16, chunk: 16, flow_steps: 4}
  image_size: 224
data:
  benchmark: libero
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
