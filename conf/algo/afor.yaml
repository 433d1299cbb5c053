# AFOR (docs/definitions.md §5): classic rewards + gap use + spring-damper R_adapt, AFOR message
# passing.
name: afor
# Eq. (1) with its own self weight and the mean over neighbours: the literal form
# (model.aggregation=afor) does not learn over team sizes 3-9 (docs/implementation.md,
# "Eq. (1): the message passing").
aggregation: afor_mean
reward:
  gap: 2.0
  adapt_weight: 3.0
  alpha: 0.6666666666666666  # 2/3: the authors' spring weight 2, damper 1
