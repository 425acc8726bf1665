# A hand-written task: one cut step and one hole on the default board.
board: {size_m: [0.60, 0.40, 0.02], mass_kg: 2.4}
seed: 7
note: written by hand for the tests   # extra top-level field, kept as metadata
operations:
  - id: cut0-00
    kind: cut             # cut | drill
    point_B: [0.10, 0.05, 0.01]   # application point, board frame [m]
    force_B: [0.0, 35.0, -12.0]   # force the tool applies to the board [N]
    torque_B: [0.0, 0.0, 0.0]     # [N m]
    duration_s: 1.5
  - id: drill0
    kind: drill
    point_B: [-0.2, -0.1, 0.01]
    force_B: [0, 0, -18]          # integers read as floats
    torque_B: [0.0, 0.0, -1.0]
    duration_s: 4e0               # YAML 1.2 style float
    bit_diameter_m: 0.006         # extra operation field, kept as metadata
