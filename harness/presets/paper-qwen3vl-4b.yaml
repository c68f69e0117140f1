description: "Table IV student: Qwen3-VL 4B + GR00T head, weights from a local folder"
base: paper-qwen35-0.8b
model:
  backbone: {family: qwen3_vl, arch: qwen3_vl_4b, weights: weights/Qwen3-VL-4B-Instruct}
