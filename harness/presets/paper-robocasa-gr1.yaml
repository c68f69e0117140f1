description: "Paper RoboCasa-GR1 run: Qwen3.5 0.8B student, one ego view, 58-D state, 29-D action, 24 envs x 20 episodes"
base: paper-qwen35-0.8b
# the benchmark brings its view, the 58-D sin-cos state, the 29-D action parts of GR00T's
# layout (meta/modality.json), 20 episodes per env and its step limit and replan interval
data:
  benchmark: robocasa-gr1
  dataset: datasets/robocasa-gr1
