description: "Tiny student on a StarVLA-layout LIBERO LeRobot dataset (image + wrist_image, 8-D state, 7-D action)"
base: tiny
data:
  benchmark: libero
model:
  # LIBERO's clients (openpi's example replans every 5) meet an 8-action chunk, whatever the tabletop
  # miniature's own chunk (docs/miniature.md)
  head: {chunk: 8}
