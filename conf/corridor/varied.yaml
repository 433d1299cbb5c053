# docs/definitions.md §2, §8: corridor=random's distribution widened to shapes it does not
# draw by default (envs.RandomCorridorConfig): winding corridors (turns: straight legs heading
# alternately to either side of +y, joined by arcs that keep the width), sharp corners (the
# smallest such arc) and rooms (a wide part between two narrow doors). The rest is
# conf/corridor/random.yaml's. Shorter legs than random's, since the arcs lengthen a corridor
# (by about 1.5 m on average). The held-out preset zigzag has sharper corners (63-67°) than
# any turn drawn here (50° at most):
#   python -m afor_trl.train corridor=varied
name: random  # drawn per sub-env at every reset, as corridor=random
length: [2.0, 4.0]  # m along the legs, entry to exit (the turns' arcs come on top)
narrow_parts: [1, 3]  # how many narrow parts
narrow_width: [0.7, 1.3]  # m, free width of a narrow part (a squeezed team: single file fits)
narrow_length: [0.3, 1.5]  # m, each
open_width: [1.2, 2.6]  # m, the rest; the top is raised to the team's nominal width + margin
open_margin: 0.3  # m
ramp_length: [0.2, 1.0]  # m, the smooth ends of a narrow part
step_fraction: 0.5  # share of narrow parts with abrupt ends (steps) instead of ramps
bend: 0.11  # sine bend of the corridors drawn without turns (a fraction of the length)
vertices: 33  # centreline vertices, uniform along it (more than random's: longer corridors)
difficulty: 1.0  # 0: no narrow parts or doors .. 1: their drawn widths (train.curriculum)
open_curriculum: false  # true: below difficulty 1, open parts narrower than the team widen too
turns: [0, 3]  # alternating turns (0: the sine bend instead); legs = turns + 1
turn_angle: [20, 50]  # degrees, each turn; each leg heads off +y by half of one (10-25°)
turn_radius: [0.6, 1.2]  # m, a smooth turn's arc, raised where the width needs more
sharp_fraction: 0.5  # share of the turns that are sharp corners (the smallest arc)
rooms: [0, 1]  # rooms, each between two doors drawn like narrow parts
room_width: [1.8, 2.8]  # m, never narrower than the open width around it
room_length: [0.6, 1.2]  # m
