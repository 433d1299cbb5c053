# @package _global_
# The shipped policies, trained on holonomic robots, executed by differential-drive (Husky-like)
# robots, with the braking layer as they ship.
name: differential_drive
title: "Differential-drive robots: holonomic-trained policies on unicycles"
description: >-
  Do the shipped policies, trained on holonomic robots, carry over to differential-drive robots
  fed the same velocity commands, as the paper's Husky robots were? The default recipe's AFOR
  policies and L&F, 5 robots, each executed with the braking layer (as the default recipe's
  policies are selected, tested and shipped) by holonomic robots (as trained) and by
  differential-drive robots (`env.drive=differential`: Husky-like unicycles, 0.555 m track,
  0.165 m wheels, wheel speeds ≤ 1 m/s equivalent, yaw rate 4·heading error, reversing
  allowed; `envs.drive`), on which the layer also caps the forward speed along the heading
  (`envs.braking.BrakingLayer.limit_speed`).
report: study
methods: [afor, lf]
formations: [circle, wedge, line]
corridors: [narrowing, random]
sizes: [5]
conditions:
  - {name: holonomic, drive: holonomic, safety: brake}
  - {name: differential, drive: differential, safety: brake}
seeding: shared
checkpoints: checkpoints/default
train_overrides: []
