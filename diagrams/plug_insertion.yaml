# Scenario: plug_insertion on the simulated FR3 station, driven by the shipped force prior.
# Every key below is optional except task; what is left out keeps the default shown here.
# Schema and checks: forcerft_drake/scenario.py. Any key can be overridden on the command
# line with --set KEY.PATH=VALUE (e.g. --set station.impedance.max_force=40).
task: plug_insertion
# controller: force_prior (force-conditioned SmolVLA) | smolvla_sft (plain SmolVLA, same
#   recipe without wrench input) | expert (scripted, force feedback) | nominal (same
#   waypoints, no force feedback) | idle
controller: force_prior
seed: 0                       # initial-state seed of run and draw
station:
  kind: sim                   # the simulated FR3 + 2F-85 + wrist F/T + two cameras
  time_step: 0.002            # s, plant and impedance-controller step, (0, 0.005]
  camera_width: 128           # px, both RGB cameras
  camera_height: 128
  cameras: true
  impedance:
    translational_stiffness: 1000.0   # N/m
    rotational_stiffness: 40.0        # N m/rad
    max_translation_error: 0.02       # m, error clip
    max_force: 60.0                   # N, protective stop
    max_torque: 8.0                   # N m, protective stop
prior:
  checkpoint: null            # default: models/priors/plug_insertion/<controller>
  latency: 0.05               # s of simulated chunk inference time, [0, 1]
actor:
  checkpoint: null            # an online checkpoint: ForceRFT = force prior + residual actor
operator:
  kind: none                  # none | scripted | spacemouse | keyboard (behind a HumanArbiter)
limits:                       # the SafetyFilter (R4)
  workspace_lower: [0.25, -0.40, 0.0]   # m, base frame
  workspace_upper: [0.80, 0.40, 0.60]
  cone_angle: 0.45            # rad between the tool axis and straight down
  max_translation_step: 0.03  # m per decision (0.3 m/s at 10 Hz)
  max_rotation_step: 0.2      # rad per decision
expert:                       # the scripted expert (collect-demos, --controller expert)
  turn_at: hover              # where it turns the plug to the opening's yaw: hover (over the
                              #   socket) | start (in place at the start pose, before moving)
  skip_turn: 0.0              # probability per seed that it skips the hover turn, touches the
                              #   socket top misaligned, lifts 3 mm and turns there
online:                       # forcerft online (R30)
  variant: forcerft           # forcerft | residual-imitation | no-dw | no-wrist
  budget_minutes: 30.0        # simulated minutes of data collection
  seed: 0
  first_episode_seed: 5000
evaluation:                   # forcerft evaluate (R29)
  episodes: 30
  first_seed: 1000
  jobs: 1
