# @package _global_
# The paper's Table I: AFOR, BL, DGNN and L&F x circle, wedge, line, 5 robots, in two recipes,
# every learned method trained, selected and scored by the recipe it is scored in, with the
# paper's numbers and its claims checked; greedy and the scripted reference beside them.
#   python -m afor_trl.experiments experiment=table1                 # both recipes
#   python -m afor_trl.experiments experiment=table1 recipe=paper source=train out=outputs/t1
name: table1
title: "Table I: methods × formations, 5 robots, in two recipes"
description: >-
  Does AFOR keep its formation better than BL, DGNN and L&F while getting through, as the
  paper's Table I says? In two recipes, each learned method trained, selected and executed by
  the recipe it is scored in: `paper` (per formation on `narrowing` with 5 robots, no braking
  layer, as the paper) and `default` (this project's: random corridors, sizes 3-9, trained
  without the braking layer, selected, tested and executed with it). Greedy (every robot
  straight to its waypoint) and the scripted reference (the centreline, template slots scaled
  to the usable width: the highest CFI a formation reaches) run with the braking layer in both,
  as reference points; L&F runs as the paper's, without it, in `paper` and with it in
  `default`. `table1_<recipe>_trajectories_<formation>.png`: the first test episode per method
  and corridor.
report: table1
methods: [afor, bl, dgnn, lf, greedy, reference]
formations: [circle, wedge, line]
sizes: [5]
conditions: [{}]  # the learned methods as selected
seeding: shared
recipes:
  paper:
    description: >-
      Each learned method trained per formation on `narrowing` with 5 robots, without the
      braking layer in training, selection and test (the paper's setup); scored on
      `narrowing`.
    checkpoints: checkpoints/paper
    corridor: narrowing
    train_overrides: [corridor=narrowing, n_robots=5, env.safety=none, env.eval_safety=null]
    # The line learns later: at 600k frames its validation SR stays at 0.0-0.4.
    formation_overrides:
      line: [train.total_frames=2100000]
    corridors: [narrowing]
    requires: {n_robots: 5, env.safety: none, env.eval_safety: null}
    method_conditions:
      greedy: {safety: brake}
      reference: {safety: brake}
  default:
    description: >-
      This project's recipe for every learned method: random corridors, team sizes 3-9,
      trained without the braking layer, validated, selected, tested and executed with it;
      scored on the presets it never trained on and on held-out random corridors.
    checkpoints: checkpoints/default
    corridor: random
    train_overrides: []
    corridors: [narrowing, bridge, curved, random]
    # The shipped recipe: n = 3-9 on random corridors (not corridor=varied's wider shapes),
    # trained without the layer, selected with it.
    requires:
      n_robots: [3, 5, 7, 9]
      env.safety: none
      env.eval_safety: brake
      corridor.turns: null  # the simulator's: none
      corridor.rooms: null
    method_conditions:
      lf: {safety: brake}
      greedy: {safety: brake}
      reference: {safety: brake}
# The keys a recipe leaves out (recipes take these otherwise).
checkpoints: checkpoints/default
corridors: [narrowing, random]
