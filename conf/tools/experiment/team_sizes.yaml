# @package _global_
# The paper's Fig. 7: AFOR's wedge at n = 3, 5, 7, 9, CFI against the tolerance δ, with the
# scripted reference (the highest CFI a formation reaches) beside it.
name: team_sizes
title: "Team sizes: CFI against δ"
description: >-
  Does one AFOR policy keep the formation at every team size? The default recipe's wedge
  policies (random corridors, sizes 3-9, trained without the braking layer, selected and
  executed with it) at n = 3, 5, 7, 9, beside the scripted reference (the centreline, template
  slots scaled to the usable width) with the layer; CFI against δ (`team_sizes.png`: one curve
  per method and team size, with its 95 % band).
report: team_sizes
methods: [afor, reference]
formations: [wedge]
corridors: [narrowing, random]
sizes: [3, 5, 7, 9]
conditions: [{}]  # AFOR as selected: with the layer
method_conditions:
  reference: {safety: brake}
seeding: shared
checkpoints: checkpoints/default
train_overrides: []
