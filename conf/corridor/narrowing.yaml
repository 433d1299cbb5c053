# docs/definitions.md §2, the authors' staircase along +y: free widths 2.4 → 1.1 m (2.4 → 1.6 m
# for circle).
name: narrowing
