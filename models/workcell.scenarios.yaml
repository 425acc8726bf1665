# Scenarios for bimanual.scenario.load_scenario. Every field of the project's own
# dataclasses (Scenario, BoardParams, ControllerGains) must be given; fields of Drake's
# MultibodyPlantConfig that are left out keep Drake's defaults.
Default: &Default
  plant_config:
    # 1 ms: the station, the hold demo and their tests. A plan's simulation
    # (bimanual.simulate.SimulationOptions.plant_time_step_s) steps this plant at 2 ms:
    # as accurate for the held board, and the plant's cost halves.
    time_step: 0.001
    discrete_contact_approximation: sap
    contact_model: hydroelastic_with_fallback
  directives:
    - add_directives:
        file: package://bimanual/workcell.dmd.yaml
  arms: [panda_left, panda_right]
  controller:
    kp: [900.0, 900.0, 900.0, 900.0, 900.0, 900.0, 900.0]
    ki: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    kd: [60.0, 60.0, 60.0, 60.0, 60.0, 60.0, 60.0]
    gripper_kp: 400.0
    gripper_kd: 40.0
  board:
    # Pine, 0.60 x 0.40 x 0.02 m at about 500 kg/m^3.
    size_m: [0.60, 0.40, 0.02]
    mass_kg: 2.4
    friction: 0.5
    # In front of the robots, level, its length between the two arms.
    X_WB:
      translation: [0.50, 0.0, 0.30]
      rotation: !Rpy { deg: [0.0, 0.0, 90.0] }
