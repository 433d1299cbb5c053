# docs/definitions.md §2, §8: a corridor drawn per sub-env at every reset
# (envs.RandomCorridorConfig), the training distribution of policies that generalise. Validation
# episodes draw from it with seeds disjoint from training, the end-of-run test with other ones
# (afor_trl.evaluation.split_seed).
name: random
length: [2.5, 5.0]  # m, entry to exit
narrow_parts: [1, 3]  # how many narrow parts
narrow_width: [0.7, 1.3]  # m, free width of a narrow part (a squeezed team: single file fits)
narrow_length: [0.3, 1.5]  # m, each
open_width: [1.2, 2.6]  # m, the rest; the top is raised to the team's nominal width + margin
open_margin: 0.3  # m
ramp_length: [0.2, 1.0]  # m, the smooth ends of a narrow part
step_fraction: 0.5  # share of narrow parts with abrupt ends (steps) instead of ramps
bend: 0.11  # bend amplitude, a fraction of the length (widths capped at 1.8 × curvature radius)
vertices: 25  # centreline vertices (steps are one vertex spacing long)
difficulty: 1.0  # 0: no narrow parts .. 1: their drawn widths (train.curriculum moves it)
open_curriculum: false  # true: below difficulty 1, open parts narrower than the team widen too
goal_room: [0.5, 0.5]  # m, the world past the goal line (the reference layout's wall 0.5 m behind it)
