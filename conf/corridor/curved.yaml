# docs/definitions.md §2 / paper Fig. 6: an S-shaped centreline with several narrow parts.
name: curved
