description: "Table IV student: InternVL 1B (InternViT-300M + Qwen2.5-0.5B LM), weights from a local folder"
base: paper-qwen35-0.8b
model:
  backbone: {family: internvl, arch: internvl_1b, weights: weights/InternVL3-1B-hf}
  image_size: 448
