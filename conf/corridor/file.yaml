# A corridor of your own, from a YAML or JSON file (format: afor_trl/files.py):
#   python -m afor_trl.train corridor=file corridor.path=my_corridor.yaml
name: file
path: null  # required: the file
