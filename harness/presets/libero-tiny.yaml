description: "Tiny student on a StarVLA-layout LIBERO LeRobot dataset (image + wrist_image, 8-D state, 7-D action)"
base: tiny
model:
  head: {hidden: 64, layers: 2, heads: 4, chunk: 8, action_dim: 7, state_dim: 8, flow_steps: 4}
  views: [agentview, wrist]
data:
  benchmark: libero
  camera_keys: [agentview=image, wrist=wrist_image]
eval:
  episodes_per_task: 50
