description: "Tiny student with the RoboCasa-GR1 interface: one ego view, 58-D state, 29-D action (24 envs x 20 episodes)"
base: tiny
model:
  head: {hidden: 64, layers: 2, heads: 4, chunk: 16, action_dim: 29, state_dim: 58, flow_steps: 4}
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
