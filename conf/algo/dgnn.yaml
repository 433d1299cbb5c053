# DGNN (Blumenkamp et al., ICRA 2022; docs/definitions.md §5): classic rewards only (no gap use,
# no R_adapt), aggregation sum_j MLP(z_j - z_i) over the neighbours within model.comm_radius.
name: dgnn
aggregation: dgnn
reward:
  gap: 0.0
  adapt_weight: 0.0
