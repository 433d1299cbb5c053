# task=corridor (the default): this project's corridor-formation env (envs/), which formation/,
# corridor/, env/ and n_robots configure, with the method's reward (algo/).
name: corridor
