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
# Slurm sends SIGUSR2 signal_delay_s (the plugin's 120) before timeout_min: the run ends its
# iteration and writes its checkpoint, then submitit requeues the job (same overrides, same run
# directory), up to max_num_timeout times, and the job continues that checkpoint.pt
# (resume=auto). On SIGTERM (preemption) a run also ends its iteration and checkpoints first. Rehearsed locally by hydra/launcher=local (tests/test_cluster.py).
max_num_timeout: 3
