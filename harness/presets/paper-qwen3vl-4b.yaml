description: "Table IV student: Qwen3-VL 4B + GR00T head, weights from a local folder"
base: paper-qwen35-0.8b
model:
  backbone: {family: qwen3_vl, arch: qwen3_vl_4b, weights: weights/Qwen3-VL-4B-Instruct}
train:
  # 4B with AdamW is ~64 GB of fp32 weights, gradients and moments per GPU replicated (DDP);
  # sharded over 4 GPUs it is ~16 GB (`thaw bench memory --preset paper-qwen3vl-4b`)
  strategy: fsdp
