# VMAS's `passage` through TorchRL's VmasEnv (pip install vmas): a team of 5 in a cross
# formation crosses a wall through one gap to goals on the other side, rewarded by the scenario
# (distance shaping, collision penalties). See task/vmas/navigation.yaml for the models.
#   python -m afor_trl.train task=vmas/passage
name: vmas/passage
scenario: passage
scenario_kwargs: {}  # passage's team is always 5 agents; e.g. n_passages
max_steps: 100
model: gnn
position_slice: [0, 2]  # passage's observation starts with the agent's position
mlp_cells: 256
centralised_critic: true
