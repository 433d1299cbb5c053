# Training config of `python -m afor_trl.train` (schemas: afor_trl/schemas.py; checked at start).
#   python -m afor_trl.train                      # one policy, wedges of 3-9, random corridors
#   python -m afor_trl.train formation=circle n_robots=7
#   python -m afor_trl.train algo=dgnn train.total_frames=1_000_000
#   python -m afor_trl.train corridor=narrowing n_robots=5  # the authors' single task
#   python -m afor_trl.train -m formation=circle,wedge,line seed=0,1
#   python -m afor_trl.train resume=outputs/<run>/checkpoint.pt <the run's own overrides>
#   python -m afor_trl.train hydra.run.dir=outputs/slurm/${oc.env:SLURM_JOB_ID}  # requeue-safe
defaults:
  - config_schema
  - task: corridor
  - formation: wedge
  - corridor: random
  - algo: afor
  - model: gnn
  - train: default
  - env: default
  - _self_

# One policy for teams of 3 to 9 (a task per size, each an equal share of every batch); an int
# trains one size, e.g. the authors' setup: corridor=narrowing n_robots=5.
n_robots: [3, 5, 7, 9]
seed: 0
device: cpu  # or cuda, cuda:1; refused at start when CUDA is not available
threads: 1  # torch's intra-op CPU threads: one keeps runs side by side from stalling each other
# auto: continue this run directory's checkpoint.pt when it has one, so that a requeued job
# (the same command and hydra.run.dir) goes on by itself; a path: continue that checkpoint
# exactly (same overrides needed); null: start afresh, refused where a checkpoint would be lost
resume: auto
logger: csv  # csv | tensorboard | wandb | mlflow | none (all but none keep metrics.csv)
logger_options:
  project: afor_trl  # wandb project
  name: null  # wandb run / mlflow experiment name; null: the run directory's
  offline: false  # wandb: write under the run directory only, `wandb sync` later
  tracking_uri: null  # mlflow server or database; null: sqlite in the run directory

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${algo.name}_${afor_run_name:${task.name},${formation.name},${corridor.name},${n_robots}}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        exclude_keys: [resume]
