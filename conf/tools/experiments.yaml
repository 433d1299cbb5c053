# Config of `python -m afor_trl.experiments` (schema: afor_trl/experiments.py, ExperimentsConfig).
#   python -m afor_trl.experiments experiment=table1
#   python -m afor_trl.experiments experiment=generalisation episodes=20
#   python -m afor_trl.experiments experiment=table1 source=train out=outputs/table1
# An experiment (experiment/<name>.yaml) sets what is evaluated: methods, formations,
# corridors, sizes, conditions, the policies' folder and the report; the keys below are how.
defaults:
  - experiments_schema
  - _self_
  - experiment: table1
  - override hydra/job_logging: stdout  # out= may be results/: no log file or .hydra/ there

source: checkpoints  # checkpoints: evaluate the policy files there; train: train what is missing
out: outputs/experiments/${name}
episodes: 100  # per cell and training seed
seed: 0  # of the episodes (seeding=shared: the same for every method)
split: test
train_seeds: [0, 1, 2]
deltas: [0.5, 0.3, 0.1, 0.03]  # CFI tolerances (m), docs/definitions.md §6
plots: true  # <name>_trajectories_<formation>.png (table1), <name>.png (team_sizes)
device: cpu  # or cuda
threads: 1

hydra:
  run:
    dir: ${out}
  output_subdir: null
