# @package _global_
# The default recipe's policies on corridors and team sizes they never trained or were
# selected on: the test split of docs/definitions.md §8.
name: generalisation
title: "Generalisation: the default recipe on held-out corridors and team sizes"
description: >-
  Does the default recipe (`python -m afor_trl.train formation=<f> seed=<s>`: random
  corridors, sizes 3-9, trained without the braking layer, selected and tested with it) get
  teams through corridors and team sizes it never trained or was selected on? Held-out random
  corridors, the presets `narrowing`, `bridge`, `curved` and the user corridor, n = 3, 5, 7, 9.
  Each training seed is scored on its own run's test episodes, so that these rows are the
  runs' own end-of-run tests. How each policy was trained (command, frames, minutes, the
  selected iteration): `checkpoints/manifest.json`; learning curves: `results/curves/default/`.
report: study
methods: [afor]
formations: [circle, wedge, line]
corridors: [random, narrowing, bridge, curved, user]
sizes: [3, 5, 7, 9]
conditions: [{}]  # as selected: with the braking layer (env.eval_safety=brake)
seeding: run
checkpoints: checkpoints/default
train_overrides: []  # source=train: the default recipe as it is
