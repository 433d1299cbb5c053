# @package _global_
# AFOR under what goes wrong on real robots: sensing noise, actuation noise, a robot that stops.
name: robustness
title: "Robustness: noise and a robot that stops"
description: >-
  How much do noise and a failing robot cost? AFOR's policies of Table I, 5 robots. Observation
  noise is added to every feature in its own units (m, m/s, unit-vector components); the
  stalled robot is slot 4 (a follower), commanded zero from step 40 (2 s) on: its teammates
  still see it and it can no longer reach its goal, so SR ≤ 80 % and team SR = 0 there by
  construction: read what happens to the other four.
report: study
methods: [afor]
formations: [circle, wedge, line]
corridors: [narrowing, random]
sizes: [5]
conditions:
  - {name: none}
  - {obs_noise: 0.02}
  - {obs_noise: 0.05}
  - {obs_noise: 0.1}
  - {action_noise: 0.1}
  - {action_noise: 0.3}
  - {stall_robot: 4}
seeding: shared
checkpoints: checkpoints/no_layer
train_overrides: [env.safety=none, env.eval_safety=null]
