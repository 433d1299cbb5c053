# docs/definitions.md §3: apex in front, arms going back, row m at (±m·0.32, −m·0.32) m.
name: wedge
