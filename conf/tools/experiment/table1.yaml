# @package _global_
# The paper's Table I: AFOR, BL, DGNN and L&F x circle, wedge, line, 5 robots, on the paper's
# corridor and on held-out random corridors, with the paper's numbers and its claims checked.
name: table1
title: "Table I: methods × formations, 5 robots"
description: >-
  Does AFOR keep its formation better than BL, DGNN and L&F while getting through, as the
  paper's Table I says? Every method's policies trained on random corridors for team sizes
  3-9, trained, selected and executed without the braking layer (the paper's setting),
  scored on `narrowing` (the paper's corridor) and on held-out random corridors. The
  policies' learning curves: `results/curves/no_layer/`; `table1_trajectories_<formation>.png`:
  the first test episode per method and corridor.
report: table1
methods: [afor, bl, dgnn, lf]
formations: [circle, wedge, line]
corridors: [narrowing, random]
sizes: [5]
conditions: [{}]  # as trained: no braking layer
seeding: shared
checkpoints: checkpoints/no_layer
# source=train: the paper's setting, no braking layer in training, selection or test
train_overrides: [env.safety=none, env.eval_safety=null]
