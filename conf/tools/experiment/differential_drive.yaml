# @package _global_
# Policies trained on holonomic robots, executed by differential-drive (Husky-like) robots.
name: differential_drive
title: "Differential-drive robots: holonomic-trained policies on unicycles"
description: >-
  Do policies trained on holonomic robots carry over to differential-drive robots fed the same
  velocity commands, as the paper's Husky robots were? AFOR's policies of Table I and L&F,
  5 robots, each executed by holonomic robots (as trained) and by differential-drive robots
  (`env.drive=differential`: Husky-like unicycles, 0.555 m track, 0.165 m wheels, wheel speeds
  ≤ 1 m/s equivalent, yaw rate 4·heading error, reversing allowed; `envs.drive`).
report: study
methods: [afor, lf]
formations: [circle, wedge, line]
corridors: [narrowing, random]
sizes: [5]
conditions:
  - {name: holonomic, drive: holonomic}
  - {name: differential, drive: differential}
seeding: shared
checkpoints: checkpoints/no_layer
train_overrides: [env.safety=none, env.eval_safety=null]
