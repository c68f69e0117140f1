description: "Tiny Qwen3.5-architecture student (hybrid linear/full attention, random init) for CPU tests"
base: tiny
model:
  backbone: {family: qwen3_5, arch: tiny}
