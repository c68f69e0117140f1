description: "Tiny student with the RoboCasa-GR1 interface: one ego view, 58-D state, 29-D action (24 envs x 20 episodes)"
base: tiny
model:
  head: {chunk: 16}
data:
  benchmark: robocasa-gr1
