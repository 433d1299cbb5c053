# A formation of your own, from a YAML or JSON file of offsets (format: afor_trl/files.py);
# n_robots must be its number of offsets:
#   python -m afor_trl.train formation=file formation.path=my_team.yaml n_robots=4
name: file
path: null  # required: the file
