# docs/definitions.md §2 / paper Fig. 1: open space, one long narrow straight section, open space.
name: bridge
