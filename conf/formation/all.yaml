# One policy for the three formations of docs/definitions.md §3: each training batch holds every
# formation (at every team size of n_robots); the template is in the observation (slot_offset).
name: [circle, wedge, line]
