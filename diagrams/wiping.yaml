# Scenario: wiping on the simulated FR3 station, driven by the shipped force prior.
# controller: force_prior (the force-conditioned SmolVLA, models/priors/<task>/force_prior)
#   | smolvla_sft (plain SmolVLA, same recipe without wrench input) | expert (scripted, force
#   feedback) | nominal (same waypoints, no force feedback) | idle
task: wiping
controller: force_prior
# prior: path/to/checkpoint   # default: models/priors/<task>/<controller>
prior_latency: 0.05         # s of simulated chunk inference time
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
