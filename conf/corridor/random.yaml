# SPEC §2: a corridor drawn per sub-env at every reset (widths, length, curvature), to generalise.
name: random
