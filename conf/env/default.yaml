# Simulator options (envs.scenario.ScenarioConfig) that the training config sets; the others are
# the simulator's own, and the reward weights come from algo.reward. The reasons for each value,
# with what they measure, are in docs/implementation.md ("The default recipe").
max_steps: 400  # 20 s episodes (the authors used 750, the simulator's default); a team crosses in
# about 10 s, and shorter episodes train better (docs/design_notes.md)
# A feature set of envs.scenario.FEATURE_SETS or a list of features: here the translation-
# invariant set plus range rays, so that a robot sees a narrowing before it reaches it.
features:
  - goal_relative
  - velocity
  - wall_distance
  - wall_vector
  - waypoint_direction
  - slot_offset
  - rays
n_rays: 8
# Each robot heads for the nearest point of its waypoint's cross-section ("gate"), not the
# centreline point ("point", docs/definitions.md §4): on bent corridors every vertex is a
# waypoint, and teams that all aim at one point jam (docs/implementation.md, "Where a robot
# heads").
waypoints: gate
# The braking layer (docs/implementation.md, "The braking layer"): each robot's command is
# capped towards teammates and walls so that it can still stop. safety is the layer of
# training: none, the paper's setting (the policies of checkpoints/no_layer/, which
# results/table1.md uses), or brake.
safety: none
# The layer of validation (which best_checkpoint.pt is), the end-of-run test and the policy's
# default execution (afor_trl.evaluate, the export); null: safety's. The recipe trains without
# the layer and selects and tests with it, which scores higher than training with it
# (docs/implementation.md, "Train without it, select with it").
eval_safety: brake
