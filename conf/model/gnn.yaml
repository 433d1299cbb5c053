# Keyword arguments of afor_trl.modules.make_afor_actor_critic. The paper gives no widths; the
# default recipe trains with 64 (docs/implementation.md, "The default recipe").
comm_radius: 2.0  # m; covers a team of 5 in any formation, stays local for larger teams
aggregation: ${algo.aggregation}  # the method's own unless overridden
normalize_by_degree: false  # the paper's plain neighbour sum
shared_trunk: false  # separate actor and critic trunks
encoder_cells: [64, 64, 64]  # + the output layer: the paper's four linear layers
latent_dim: 64
head_cells: 64
message_cells: 64  # DGNN's message MLP only
# The critic's own widths (null: the actor's); with shared_trunk only critic_head_cells may be
# set. A 32-wide critic makes an update 15–20 % cheaper but solves fewer training seeds than the
# 64-wide one (docs/implementation.md, "Training cost"; docs/design_notes.md).
critic_encoder_cells: null
critic_latent_dim: null
critic_head_cells: null
