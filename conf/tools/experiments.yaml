# Config of `python -m afor_trl.experiments` (schema: afor_trl/experiments.py).
#   python -m afor_trl.experiments experiment=table1 source=checkpoints
#   python -m afor_trl.experiments experiment=team_sizes source=checkpoints
#   python -m afor_trl.experiments experiment=table1 source=train out=outputs/table1
defaults:
  - experiments_schema
  - override hydra/job_logging: stdout  # out= may be results/: no log file or .hydra/ there
  - _self_

experiment: table1  # table1 | team_sizes
source: checkpoints  # checkpoints: evaluate the policy files there; train: train what is missing
checkpoints: checkpoints/no_layer  # folder of policy files (the repository's, trained without the braking layer)
out: outputs/experiments/${experiment}
episodes: 100  # per cell and training seed, from the test split
seed: 0  # of the episodes: the same for every method
train_seeds: [0, 1, 2]
deltas: [0.5, 0.3, 0.1, 0.03]  # CFI tolerances (m), SPEC §6
methods: null  # null: the experiment's (table1: afor, bl, dgnn, lf; team_sizes: afor)
formations: null  # table1: circle, wedge, line; team_sizes: wedge
corridors: null  # both: narrowing, random
sizes: null  # table1: 5; team_sizes: 3, 5, 7, 9
train_overrides: []  # extra overrides of the training runs that source=train starts (they
# train, select and test with env.safety=none env.eval_safety=null, the paper's setting,
# unless these say otherwise, e.g. env.eval_safety=brake)
plots: true  # table1_trajectories_<formation>.png, team_sizes.png
device: cpu  # or cuda
threads: 1

hydra:
  run:
    dir: ${out}
  output_subdir: null
