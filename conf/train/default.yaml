# PPO settings. Frames are team-steps (one sub-env step, all robots), as the collector counts.
# On the single task (wedge of 5, narrowing) 4 epochs of 1,000-frame minibatches per 6,000-frame
# batch take 1.15 s per iteration on one CPU thread, where TorchRL's MAPPO settings (10 epochs of
# 400) and 128-wide modules take about six times as long. The default run (random corridors,
# n = 3, 5, 7, 9: four tasks of 30 sub-envs, 50 steps each per batch) takes about 2.5 s per
# iteration; with four tasks, 120 sub-envs and 2,000-frame minibatches are 1.4x and 1.15x cheaper
# per iteration than 60 and 1,000 (the per-step and per-call overheads are per task).
# Validated with the braking layer (env.eval_safety=brake), the validation SR is 0.97-1.00 at
# every evaluation from 240k frames, about 10-12 min on one CPU thread, and 1.2M frames score no
# higher (docs/implementation.md, "The default recipe"; docs/design_notes.md).
total_frames: 600_000
frames_per_batch: 6_000
num_envs: 120  # 50 steps per sub-env per batch
epochs: 4
minibatch_size: 2_000
lr: 5.0e-4
schedule: linear  # linear | cosine | constant
clip_epsilon: 0.2
gamma: 0.99
lmbda: 0.95
# 1e-2 keeps the policy's noise up while it is stuck in ledge traps and deadlocks, where 1e-3 lets
# it shrink (docs/design_notes.md).
entropy_coef: 1.0e-2
critic_coef: 1.0
separate_losses: false  # with model.shared_trunk: true, the value loss leaves the trunk alone
normalize_advantage: true
max_grad_norm: 1.0
target_kl: null  # stop an iteration's epochs once a minibatch's approximate KL > 1.5 × this
# Iterations between evaluations (0: only after the last one). The deterministic policy's SR
# swings between evaluations, so frequent ones are what best_checkpoint.pt selects from
# (docs/design_notes.md); 100 episodes take about 3 s on one CPU thread. They are the
# validation split (afor_trl.evaluation): seeds disjoint from training, shared among the tasks
# of a run over several formations or team sizes (rounded up to whole episodes per task).
eval_every: 20
eval_episodes: 100
# Which validation best_checkpoint.pt keeps (afor_trl/selection.py, docs/implementation.md
# "Selecting the checkpoint"): formation: those with a validation SR >= select_min_sr first,
# then the best formation score (mean CFI over the four deltas, less 0.1 per m/s^2 of mean
# acceleration and 0.1 per lateral reversal per second); sr: SR, team success, formation error.
selection: formation
select_min_sr: 0.98
checkpoint_every: 10  # iterations; a checkpoint is also written at the end and on Ctrl-C
# Start the training sub-envs at random points of an episode (their first episodes are truncated
# early), so that each batch mixes early and late phases instead of all sub-envs in lockstep.
stagger_episodes: true
# At the end, best_checkpoint.pt on the test split: held-out random corridors, the presets the
# run did not train on and a user corridor, at every formation and team size of the run plus
# test_team_sizes (e.g. [3,5,7,9]); episodes per cell (0: no test). Written to test_metrics.*
test_episodes: 100
test_team_sizes: null
# Curriculum (corridor=random only): `success` starts the narrow parts at curriculum_start of
# their drawn depth (corridor.difficulty) and deepens them by curriculum_step whenever the
# training SR reaches curriculum_threshold at a level that has lasted a whole episode's worth of
# iterations (so that the SR is of episodes drawn at that level). Logged as train/difficulty.
curriculum: success
curriculum_start: 0.0
curriculum_step: 0.1
curriculum_threshold: 0.6
# Imitation of a scripted controller (reference | greedy | lf; null: PPO alone): every PPO step
# adds teacher_coef × the mean squared gap, in units of v_max, between the policy's deterministic
# action and the teacher's command in the same state, a weight falling linearly to 0 over the
# first teacher_until of the run (null: constant).
# teacher_frames > 0: before PPO, the actor is fitted to the teacher's commands (teacher_epochs
# epochs) over that many team-steps driven by the teacher, executed as the policy is.
teacher: null
teacher_coef: 1.0
teacher_until: null
teacher_frames: 0
teacher_epochs: 10
