description: "Tiny InternVL-architecture student (InternViT + Qwen2 LM, random init) for CPU tests"
base: tiny
model:
  backbone: {family: internvl, arch: tiny}
