description: "Tiny student with the RoboCasa-GR1 interface: one ego view, 58-D state, 29-D action (24 envs x 20 episodes)"
base: tiny
model:
  head: {hidden: 64, layers: 2, heads: 4, chunk: 16, action_dim: 29, state_dim: 58, flow_steps: 4}
  views: [ego]
data:
  benchmark: robocasa-gr1
  camera_keys: [ego=ego_view]
eval:
  episodes_per_task: 20
