# The default recipe with the feedback reference as a teacher (docs/implementation.md
# "Learning from a teacher"; results/formation.md): the actor is first cloned from 48,000
# team-steps the teacher drives (with the braking layer, as the policy is executed), then
# trained by PPO with the imitation term at weight 1 throughout, for 300k frames.
#   python -m afor_trl.train formation=wedge train=teacher
defaults:
  - default
  - _self_
total_frames: 300_000
teacher: feedback
teacher_coef: 1.0
teacher_until: null
teacher_frames: 48_000
teacher_epochs: 10
