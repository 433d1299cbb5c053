# BL (docs/definitions.md §5): AFOR without the damper, alpha = 1 (spring only); the authors' wedge
# env.
# Drop R_adapt entirely with algo.reward.adapt_weight=0.
name: bl
# Eq. (1) with its own self weight and the mean over neighbours: the literal form
# (model.aggregation=afor) does not learn over team sizes 3-9 (docs/implementation.md,
# "Eq. (1): the message passing").
aggregation: afor_mean
reward:
  gap: 2.0
  adapt_weight: 3.0
  alpha: 1.0
