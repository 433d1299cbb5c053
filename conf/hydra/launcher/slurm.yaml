# @package hydra.launcher
# Slurm through submitit, for sweeps on a cluster. Needs the plugin on the submitting machine:
#   pip install hydra-submitit-launcher
# then, e.g. (one job per cell, 18 jobs):
#   python -m afor_trl.train -m hydra/launcher=slurm device=cuda \
#       formation=circle,wedge,line n_robots=3,5,7 seed=0,1 hydra.launcher.partition=gpu
# Every field of the plugin's SlurmQueueConf can be set here or on the command line.
defaults:
  - submitit_slurm

timeout_min: 720
nodes: 1
tasks_per_node: 1
cpus_per_task: 8
gpus_per_node: 1
mem_gb: 32
partition: null  # your cluster's partition
array_parallelism: 32  # jobs of the sweep running at once
# Requeues after a timeout or preemption; each job continues its own run directory's
# checkpoint (resume=auto), having checkpointed on Slurm's SIGTERM.
max_num_timeout: 3
