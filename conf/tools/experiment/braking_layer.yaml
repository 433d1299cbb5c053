# @package _global_
# What the braking layer does to each method, beside a controller without any formation.
name: braking_layer
title: "The braking layer: every method without and with it"
description: >-
  What does the braking layer (`env.safety=brake`) do, and what do the policies add to it?
  AFOR's policies of Table I (trained without the layer) executed without and with it, and
  two scripted controllers: L&F and greedy (every robot straight to its own waypoint at full
  speed, no formation: what the layer alone achieves). SR counts a robot only if it reached
  its goal with no blocked move, so the layer's stops are not collisions but its failures
  to stop are. The formation figures tell a policy that adapts its formation from one that
  merely gets through.
report: study
methods: [afor, lf, greedy]
formations: [circle, wedge, line]
corridors: [narrowing, bridge, curved, random, user]
sizes: [5]
conditions:
  - {name: "safety=none", safety: none}
  - {name: "safety=brake", safety: brake}
seeding: shared
checkpoints: checkpoints/no_layer
train_overrides: [env.safety=none, env.eval_safety=null]
