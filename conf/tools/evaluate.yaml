# Config of `python -m afor_trl.evaluate` (schema: afor_trl/evaluate.py, EvaluateConfig).
#   python -m afor_trl.evaluate checkpoint=checkpoints/default/afor_wedge_n3-5-7-9_random_s0.pt
#   python -m afor_trl.evaluate checkpoint='[a.pt,b.pt,c.pt]' corridor=narrowing
#   python -m afor_trl.evaluate algo=lf formation=line corridor=bridge
#   python -m afor_trl.evaluate algo=greedy safety=brake corridor=random n_robots=5
defaults:
  - evaluate_schema
  - _self_

checkpoint: null  # a policy file or best_checkpoint.pt, or a list of them (training seeds)
algo: null  # lf: the leader-follower controller instead of a checkpoint; greedy: each robot
# straight to its waypoint (a reference for the braking layer)
formation: null  # circle | wedge | line; default: the checkpoint's first
corridor: null  # narrowing | bridge | curved | random (test split) | user | a YAML/JSON file
n_robots: null  # default: the checkpoint's first team size (L&F: 5)
episodes: 100
seed: 0  # the episodes' seed (with the cell and the split); the same for every method
split: test  # or validation
deltas: [0.5, 0.3, 0.1, 0.03]  # CFI tolerances (m), docs/definitions.md §6
max_steps: null  # default: the checkpoint's env.max_steps
drive: null  # holonomic | differential (envs.drive, Husky-like); default: the checkpoint's
# none | brake: the braking layer (docs/implementation.md); default: the layer the checkpoint
# was selected with (env.eval_safety, else env.safety)
safety: null
# Robustness: Gaussian noise on every observation feature (its units) and on the commands
# (m/s), and a robot (slot) that stops responding from stall_step on.
obs_noise: 0.0
action_noise: 0.0
stall_robot: null
stall_step: 40
# central (as trained) | decentralised: each robot on its own observation and the messages it
# receives within comm_radius (null: the trained radius), lost with probability message_drop,
# message_delay steps late (afor_trl.decentralised)
execution: central
comm_radius: null
message_drop: 0.0
message_delay: 0
out: outputs/evaluate/${now:%Y-%m-%d}/${now:%H-%M-%S}
plots: true  # trajectories.png (paper Fig. 5 style) and episode.gif
device: cpu
threads: 1

hydra:
  run:
    dir: ${out}
