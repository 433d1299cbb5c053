# docs/definitions.md §3: side by side across the direction of travel, 0.5 m apart.
name: line
