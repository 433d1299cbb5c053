# @package _global_
# The paper's Fig. 7: AFOR's wedge at n = 3, 5, 7, 9, CFI against the tolerance δ.
name: team_sizes
title: "Team sizes: CFI against δ"
description: >-
  Does one AFOR policy keep the formation at every team size? The wedge policies of Table I
  (random corridors, sizes 3-9, no braking layer) at n = 3, 5, 7, 9, CFI against δ
  (`team_sizes.png`: one curve per team size, with its 95 % band).
report: team_sizes
methods: [afor]
formations: [wedge]
corridors: [narrowing, random]
sizes: [3, 5, 7, 9]
conditions: [{}]
seeding: shared
checkpoints: checkpoints/no_layer
train_overrides: [env.safety=none, env.eval_safety=null]
