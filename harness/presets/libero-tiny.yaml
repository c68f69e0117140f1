description: "Tiny student on a StarVLA-layout LIBERO LeRobot dataset (image + wrist_image, 8-D state, 7-D action)"
base: tiny
data:
  benchmark: libero
