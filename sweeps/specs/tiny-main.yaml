# Tiny-scale twin of paper-main.yaml (same axes and cell count; tiny presets, 200-step CPU training; teacher layers fit the tiny teachers).
name: tiny-main
description: "Main comparison: 0.8B Qwen3.5 student, distilled vs not, LIBERO and RoboCasa-GR1 (tiny scale, CPU)"
table: I+II
study: main
base: tiny
set: {align.teacher: cosmos3-nano}
axes:
  benchmark:
    data.benchmark: [libero, robocasa-gr1]
    data.dataset: [datasets/tiny-libero, datasets/tiny-robocasa-gr1]
    labels: [libero, gr1]
  align.weight: [0.0, 0.5]
protocol: {seeds: [0, 1], device_slots: [a100, rtx5090]}
teachers:
  cosmos3-nano: {weights: weights/tiny-cosmos3-nano, layer: 1, image_size: 64}
