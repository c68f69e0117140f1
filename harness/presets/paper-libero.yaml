description: "Paper LIBERO run: Qwen3.5 0.8B student on a StarVLA-layout LIBERO LeRobot dataset, 4 suites x 10 tasks x 50 episodes"
base: paper-qwen35-0.8b
data:
  benchmark: libero
  dataset: datasets/libero
