# A tiny budget to check that everything runs (tests, a new machine): two iterations.
# Pair it with a short episode, e.g. `train=smoke env.max_steps=50`.
defaults:
  - default
  - _self_
total_frames: 800
frames_per_batch: 400
num_envs: 8
epochs: 2
minibatch_size: 100
eval_every: 1
eval_episodes: 4
checkpoint_every: 1
test_episodes: 4
