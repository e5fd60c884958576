# Scenario: wiping on the simulated FR3 station, driven by the scripted expert.
# controller: expert (force feedback) | nominal (same waypoints, no force feedback) | idle
task: wiping
controller: expert
seed: 0
station:
  time_step: 0.002          # s, plant and impedance-controller step
  camera_width: 128         # px, both RGB cameras
  camera_height: 128
  cameras: true
  impedance:
    translational_stiffness: 1000.0   # N/m
    rotational_stiffness: 40.0        # N m/rad
    max_translation_error: 0.02       # m, error clip
    max_force: 60.0                   # N, protective stop
    max_torque: 8.0                   # N m, protective stop
