# Tiny-scale twin of paper-students.yaml (same axes and cell count; tiny presets, 200-step CPU training; teacher layers fit the tiny teachers).
name: tiny-students
description: "Student scale x backbone (Qwen3.5-0.8B, InternVL-1B, Qwen3-VL-4B) x align on/off (tiny scale, CPU)"
table: IV
study: students
base: tiny
set: {align.teacher: cosmos3-nano, data.benchmark: robocasa-gr1, data.dataset: datasets/tiny-robocasa-gr1}
axes:
  student:
    preset: [tiny-qwen35, tiny-internvl, tiny]
    labels: [qwen35, internvl, qwen3vl]
  align.weight: [0.0, 0.5]
protocol: {seeds: [0], device_slots: [a100]}
teachers:
  cosmos3-nano: {weights: weights/tiny-cosmos3-nano, layer: 1, image_size: 64}
