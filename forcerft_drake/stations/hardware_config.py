"""The real cell's settings (``station.hardware`` of a scenario): device addresses, frames,
tool load, watchdog limits (issue 12). The defaults describe the simulated cell of
``models/`` so that ``station: {kind: hardware, loopback: true}`` rehearses exactly it; a
real cell measures its own (docs/hardware.md).

No ``from __future__ import annotations``: Drake's YAML loader reads these types.
"""

from dataclasses import dataclass, field


@dataclass
class HardwareConfig:
    # FR3 through franky-control.
    robot_host: str = "172.16.0.2"  # the FCI address (Franka's default on the control box)
    ee_to_tcp: list[float] = field(default_factory=lambda: [0.0] * 6)  # x y z r p y of the
    # TCP in franky's end-effector frame (identity: Desk's end effector is the TCP)
    # Collision thresholds (franky set_collision_behavior): above the station's own
    # protective stop (station.impedance.max_force/max_torque) so that the station stops
    # first and the robot's reflex is the backstop.
    collision_force: float = 80.0  # N, every Cartesian axis
    collision_torque: float = 30.0  # N m, every joint
    # s between the station's ticks: read the devices, check them, move the impedance
    # reference (franky's own loop runs at 1 kHz in C++); the watchdogs' resolution.
    loop_period: float = 0.004
    # SCHED_FIFO priority (1-99) of the station's paced loop and its drivers' threads while
    # connected; 0 keeps the default scheduler. The prior's worker thread stays at the
    # default; on loopback the devices' process (the sensor and gripper fakes) runs one
    # below and the simulated cell at the default (it lags when it cannot keep up, where
    # at real-time priority it would take a core and starve the fakes). Needs
    # CAP_SYS_NICE (root, or an rtprio limit, as libfranka's setup gives).
    # docs/hardware.md, "Real-time priority".
    realtime_priority: int = 0
    # The move to each episode's sampled start pose (R29), after the operator's reset and
    # before the first decision: franky's relative dynamics factor, the fraction of its
    # Cartesian velocity, acceleration and jerk limits (1.7-3 m/s, by libfranka build).
    # Slow, since the held object travels near the fixtures: 0.05 is at most 8.5-15 cm/s
    # (franky's README starts there too); at most 0.2.
    start_speed_factor: float = 0.05
    # Where the move ends farther than this from the start pose, the trial starts from
    # another state than the simulation's: a protective stop (start_pose), not a start.
    start_tolerance: float = 0.002  # m
    start_angle_tolerance: float = 0.0175  # rad (1 deg)

    # OnRobot HEX-E (Ethernet DAQ over UDP).
    ft_host: str = "192.168.1.1"  # the Compute Box's address (OnRobot's default)
    ft_port: int = 49152
    ft_speed_ms: int = 1  # ms between samples: 1 kHz
    ft_filter: int = 0  # the sensor's own filter: 0 none (the WrenchFilter does R1's)
    ft_timeout: float = 0.02  # s without an accepted sample: protective stop
    ft_force_range: float = 200.0  # N, HEX-E nominal capacity: a reading at it is saturated
    ft_torque_range: float = 10.0  # N m
    ft_bias_at_start: bool = True  # zero the sensor when the station connects (at rest)
    # The sensor frame in the TCP frame (x y z r p y): the models' HEX-E sits 145 mm above
    # the TCP, axes aligned.
    sensor_in_tcp: list[float] = field(default_factory=lambda: [0.0, 0.0, -0.145, 0.0, 0.0,
                                                                0.0])
    # Tool load distal to the sensor (gripper and fingers of models/tool): compensated as
    # the simulated sensor does.
    tool_mass: float = 0.925  # kg
    tool_com: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0586])  # m, sensor
    # frame

    # Robotiq 2F-85 (Modbus RTU).
    gripper_port: str = "/dev/ttyUSB0"
    gripper_device_id: int = 9
    gripper_timeout: float = 0.1  # s per Modbus request: a timeout is a protective stop
    gripper_poll_period: float = 0.02  # s between status reads
    gripper_speed: int = 255  # speed byte (0..255)
    gripper_force: int = 128  # force byte (0..255)

    # Cameras (pyrealsense2): serial numbers; frames are resized to the station's size.
    camera_ext_serial: str = ""
    camera_wrist_serial: str = ""
    camera_fps: int = 30
    camera_max_age: float = 0.2  # s: an older frame holds the decision
    camera_stale_stop: float = 1.0  # s of stale frames: protective stop

    # Loopback rehearsal (station.loopback): how often the cell renders its cameras.
    loopback_camera_fps: float = 10.0
    loopback_start_timeout: float = 120.0  # s for the cell's process to come up
    # The cell's robot (and the object in its hand) starts this far from the sampled start
    # pose (x y z in the base frame, m; r p y about the TCP, rad), as an operator's reset
    # leaves it: rehearses the move to the start pose.
    loopback_start_offset: list[float] = field(default_factory=lambda: [0.0] * 6)
