description: "Paper RoboCasa-GR1 run: Qwen3.5 0.8B student, one ego view, 58-D state, 29-D action, 24 envs x 20 episodes"
base: paper-qwen35-0.8b
model:
  head: {hidden: 1024, layers: 16, heads: 16, chunk: 16, action_dim: 29, state_dim: 58, flow_steps: 4}
  views: [ego]
data:
  benchmark: robocasa-gr1
  camera_keys: [ego=ego_view]
  # GR00T's GR1 dataset layout (meta/modality.json): the arms+waist parts, the state as sin-cos
  state_parts: [left_arm, right_arm, left_hand, right_hand, waist]
  action_parts: [left_arm, right_arm, left_hand, right_hand, waist]
  state_sin_cos: true
eval:
  episodes_per_task: 20
