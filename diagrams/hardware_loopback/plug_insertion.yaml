# Scenario: plug_insertion on the HardwareStation in loopback (issue 12): the real drivers
# (franky-control's API, the HEX-E's UDP protocol, the 2F-85's Modbus RTU, the cameras)
# against the shipped fakes, whose world is a SimStation in a process of its own, paced to
# wall-clock time. `forcerft run diagrams/hardware_loopback/plug_insertion.yaml
# --controller expert` rehearses a real cell's episode on this machine.
# A real cell: copy this file, set loopback: false and the hardware addresses
# (docs/hardware.md). Schema and checks: forcerft_drake/scenario.py and
# forcerft_drake/stations/hardware_config.py.
task: plug_insertion
controller: force_prior
seed: 0
station:
  kind: hardware
  loopback: true              # the fakes of forcerft_drake/hardware/fake_*.py
  time_step: 0.002            # s, the station's loop and (loopback) the plant's step
  camera_width: 128
  camera_height: 128
  cameras: true
  impedance:                  # franky's impedance motion and the station's stop
    translational_stiffness: 1000.0   # N/m
    rotational_stiffness: 40.0        # N m/rad
    max_translation_error: 0.02       # m, error clip
    max_force: 60.0                   # N, protective stop on the HEX-E's reading
    max_torque: 8.0                   # N m
  hardware:
    robot_host: 172.16.0.2    # ignored in loopback (the franky stand-in)
    collision_force: 80.0     # N, franky set_collision_behavior
    collision_torque: 30.0    # N m
    start_speed_factor: 0.05  # franky's dynamics factor, move to the start pose (R29)
    realtime_priority: 0      # SCHED_FIFO 1-99 for the paced loop (needs CAP_SYS_NICE);
                              #   50 meets the 5 ms jitter goal here (docs/hardware.md)
    ft_host: 192.168.1.1      # ignored in loopback (a FakeHexE on 127.0.0.1)
    ft_port: 49152
    ft_speed_ms: 1            # 1 kHz
    ft_timeout: 0.02          # s without a sample: protective stop
    sensor_in_tcp: [0.0, 0.0, -0.145, 0.0, 0.0, 0.0]
    tool_mass: 0.925          # kg, models/tool
    tool_com: [0.0, 0.0, 0.0586]
    gripper_port: /dev/ttyUSB0  # ignored in loopback (a pseudo-terminal)
    gripper_timeout: 0.5      # s per Modbus request (see docs/hardware.md, "Loopback")
    camera_max_age: 0.2       # s: older frames hold the decision
    camera_stale_stop: 1.0    # s of stale frames: protective stop
    loopback_camera_fps: 10.0
operator:
  kind: none
