# Tiny-scale twin of paper-teacher.yaml (same axes and cell count; tiny presets, 200-step CPU training; teacher layers fit the tiny teachers).
name: tiny-teacher
description: "Teacher ablation on LIBERO: Cosmos3-Nano vs Fast-WAM vs V-JEPA2-AC (tiny scale, CPU)"
table: VI
study: teacher
base: tiny
set: {data.benchmark: libero, data.dataset: datasets/tiny-libero, align.weight: 0.5}
axes:
  teacher:
    align.teacher: [cosmos3-nano, fast-wam, vjepa2-ac]
    labels: [cosmos3-nano, fast-wam, vjepa2-ac]
protocol: {seeds: [0, 1], device_slots: [a100, rtx5090]}
teachers:
  cosmos3-nano: {weights: weights/tiny-cosmos3-nano, layer: 1, image_size: 64}
  fast-wam: {weights: weights/tiny-fast-wam, layer: 2, image_size: 64}
  vjepa2-ac: {weights: weights/tiny-vjepa2-ac, image_size: 64, clip_frames: 1}
