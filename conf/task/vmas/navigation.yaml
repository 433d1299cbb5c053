# VMAS's `navigation` through TorchRL's VmasEnv (pip install vmas): each agent reaches its own
# goal, rewarded by the scenario (distance shaping, a collision penalty). Trained by this
# project's PPO loop (train/) with the model/ modules (model=gnn, the graph over the agents'
# positions, radius model.comm_radius in the scenario's units) or MAPPO's MLPs (model=mlp).
#   python -m afor_trl.train task=vmas/navigation                # AFOR's modules
#   python -m afor_trl.train task=vmas/navigation algo=dgnn      # DGNN's message passing
#   python -m afor_trl.train task=vmas/navigation task.model=mlp # MAPPO's MLPs
# Any kwarg of the scenario: task.scenario_kwargs.<name>=<value>. docs/vmas.md
name: vmas/navigation
scenario: navigation
scenario_kwargs:
  n_agents: 5
max_steps: 100
model: gnn
position_slice: [0, 2]  # navigation's observation starts with the agent's position
mlp_cells: 256  # model=mlp: TorchRL's MAPPO recipe's width (2 hidden layers, Tanh)
centralised_critic: true  # model=mlp: MAPPO; false: IPPO
