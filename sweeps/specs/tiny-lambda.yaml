# Tiny-scale twin of paper-lambda.yaml (same axes and cell count; tiny presets, 200-step CPU training; teacher layers fit the tiny teachers).
name: tiny-lambda
description: "Alignment weight lambda in {0, 0.1, 0.25, 0.5, 1, 2}, 0.8B student, RoboCasa-GR1 (tiny scale, CPU)"
table: lambda
study: lambda
base: tiny
set: {align.teacher: cosmos3-nano, data.benchmark: robocasa-gr1, data.dataset: datasets/tiny-robocasa-gr1}
axes:
  align.weight: [0.0, 0.1, 0.25, 0.5, 1.0, 2.0]
protocol: {seeds: [0, 1], device_slots: [a100, rtx5090]}
teachers:
  cosmos3-nano: {weights: weights/tiny-cosmos3-nano, layer: 1, image_size: 64}
