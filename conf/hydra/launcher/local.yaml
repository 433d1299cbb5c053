# @package hydra.launcher
# The Slurm launcher's path (slurm.yaml) on this machine, through submitit's local executor:
# each job is pickled, run by `python -m submitit.core._submit` under a controller process,
# and requeued on submitit's timeout/preemption signal (SIGUSR2) as on Slurm. For checking a
# sweep before sending it to a cluster (tests/test_cluster.py); the jobs run all at once.
#   pip install hydra-submitit-launcher
#   python -m afor_trl.train -m hydra/launcher=local train=smoke env.max_steps=50 \
#       corridor=narrowing n_robots=5 seed=0,1
# Job logs and pickles: <sweep dir>/.submitit/<job id>/. Fields: the plugin's LocalQueueConf.
defaults:
  - submitit_local

# Minutes before the controller signals (30 s ahead) and then kills a job. At 10 or less, any
# SIGUSR2 counts as a timeout (submitit's rule), so each requeue spends one of the 3 the local
# executor allows (its max_num_timeout; this config cannot change it).
timeout_min: 5
nodes: 1  # the local executor runs one node only
tasks_per_node: 1
cpus_per_task: 1  # not enforced locally: `threads=1` (the default) keeps each job on one thread
gpus_per_node: 0  # the jobs see the first N GPUs (CUDA_VISIBLE_DEVICES): device=cuda needs 1
mem_gb: null  # not enforced locally
