# docs/definitions.md §2: held out of training: three sharp alternating corners of 63-67° (no
# turn of corridor=varied exceeds 50°), a 0.95 m narrow part right after the first corner and
# a 2.2 m room between two narrow doors.
name: zigzag
