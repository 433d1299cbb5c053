# BL (SPEC §5): AFOR without the damper, alpha = 1 (spring only); the authors' wedge env.
# Drop R_adapt entirely with algo.reward.adapt_weight=0.
name: bl
aggregation: afor
reward:
  gap: 2.0
  adapt_weight: 3.0
  alpha: 1.0
