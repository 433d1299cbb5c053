# docs/definitions.md §3: n robots evenly on a circle (radius 0.6 m for n = 5, grown for larger
# teams).
name: circle
