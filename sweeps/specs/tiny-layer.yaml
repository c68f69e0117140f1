# Tiny-scale twin of paper-layer.yaml (same axes and cell count; tiny presets, 200-step CPU training; teacher layers fit the tiny teachers).
name: tiny-layer
description: "Aligned student layer at a quarter schedule (7.5k of 30k steps) (tiny scale, CPU)"
table: V
study: layer
base: tiny
set: {align.teacher: cosmos3-nano, data.benchmark: robocasa-gr1, data.dataset: datasets/tiny-robocasa-gr1, train.steps: 50, align.weight: 0.5}
axes:
  align.layer: ["1/3", "1/2", "2/3", final]
protocol: {seeds: [0], device_slots: [a100]}
teachers:
  cosmos3-nano: {weights: weights/tiny-cosmos3-nano, layer: 1, image_size: 64}
