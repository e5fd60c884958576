"""Scenario files (``diagrams/*.yaml``): one typed document that every command reads.

The schema is a tree of dataclasses loaded with Drake's ``yaml_load_typed``, the convention
of Drake's own scenario files and of RussTedrake/manipulation's station: a key the schema
does not know, or a value of the wrong type, is an error, and a key left out keeps its
default. Sections:

- ``task``: plug_insertion | ring_on_peg | wiping;
- ``controller``: expert | nominal | idle | force_prior | smolvla_sft | teleop (a human
  drives the TCP with the operator's device, through the SafetyFilter: demonstrations);
- ``seed``: the initial-state seed of ``forcerft run`` and ``draw``;
- ``station``: ``kind: sim`` (the simulated FR3 station) and its settings (time step,
  cameras, the impedance controller and its protective stop), or ``kind: hardware`` (the
  real cell; ``loopback: true`` against the shipped fakes) with ``hardware``'s devices;
- ``prior``: the prior's checkpoint (default: the shipped one of the task and controller)
  and its simulated inference latency;
- ``actor``: an online checkpoint whose residual actor runs on the force prior (ForceRFT);
- ``operator``: none | scripted (the task's corrective operator, R30) | spacemouse |
  keyboard, behind the HumanArbiter (R11), with the teleoperation speeds;
- ``limits``: the SafetyFilter's limits (R4);
- ``expert``: how the scripted expert demonstrates (plug insertion: where it turns the plug,
  ``turn_at: hover | start``, and ``skip_turn``, the probability that it skips the hover
  turn and recovers from the socket top; plug insertion and ring-on-peg: ``miss``, the
  probability that it misses the fixture's axis by up to ``miss_radius`` and recovers from
  the fixture's top, and ``recover_height``, where it recovers; wiping: ``stroke_order:
  listed | nearest``, ``between_strokes: lift | slide`` and ``finish: in_place | centre``, for
  ``wipe: strokes``, or ``wipe: sweeps`` with ``sweep_start: nearest | corner``);
- ``online``: the online run (R30): variant, budget, seeds, checkpoint cadence;
- ``evaluation``: episodes and first seed of ``forcerft evaluate`` (R29).

Checkpoint paths in a file are relative to the file, so a scenario travels with its
checkpoints; paths given on the command line are relative to the working directory.

Command-line flags override single keys (``overrides``: dotted key paths such as
``station.impedance.max_force``). Every problem is one ForceRFTError line naming the file
and the key path.

No ``from __future__ import annotations`` here or in the modules of the schema's classes:
Drake's loader reads the fields' types at run time and cannot resolve strings.
"""

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.stations.hardware_config import HardwareConfig
from forcerft_drake.stations.sim_station import StationConfig
from forcerft_drake.systems.safety_filter import SafetyLimits

# Literal so that loading a scenario does not import the controller (and torch): a test
# keeps them equal to controller.PRIOR_CONTROLLERS / tasks.CONTROLLERS.
PRIOR_CONTROLLERS = ("force_prior", "smolvla_sft")
SCRIPTED_CONTROLLERS = ("expert", "nominal", "idle")
TELEOP_CONTROLLER = "teleop"  # = controller.TELEOP_CONTROLLER
ALL_CONTROLLERS = (*SCRIPTED_CONTROLLERS, *PRIOR_CONTROLLERS, TELEOP_CONTROLLER)
OPERATORS = ("none", "scripted", "spacemouse", "keyboard")
HUMAN_OPERATORS = ("spacemouse", "keyboard")
STATION_KINDS = ("sim", "hardware")
VARIANTS = ("forcerft", "residual-imitation", "no-dw", "no-wrist")  # = rl.checkpoints'
DIAGRAMS = Path(__file__).resolve().parents[1] / "diagrams"
# The move to the start pose (R29) runs unattended while the object is in the hand: a
# fifth of franky's limits (up to 0.6 m/s) is as fast as it may go.
MAX_START_SPEED_FACTOR = 0.2


@dataclass
class HardwareSection(HardwareConfig):
    """``station.hardware``: the real cell's addresses, frames, tool load and watchdog
    limits (stations/hardware_config.py; issue 12)."""


@dataclass
class StationSection(StationConfig):
    """``station``: which station, and its settings. ``kind: hardware`` is the real cell
    (stations/hardware_station.py) with ``hardware``'s devices; ``loopback: true`` runs its
    drivers against the shipped fakes, whose world is a SimStation with the settings
    above (R4, R29: the same acceptance and stop rules on both)."""

    kind: str = "sim"
    loopback: bool = False
    hardware: HardwareSection = field(default_factory=HardwareSection)


@dataclass
class PriorSection:
    checkpoint: str | None = None  # default: models/priors/<task>/<controller>
    latency: float = 0.05  # s of simulated chunk inference time (= controller.DEFAULT_LATENCY)
    # HOST:PORT of a policy server (python -m lerobot_policy_force_smolvla.policy_server) that
    # computes the chunks instead of this process; the checkpoint's JSON files are read here.
    server: str | None = None
    # The flow-matching decoder's initial noise is N(0, noise_scale^2 I): 1 is SmolVLA's
    # sampler; 0 decodes the flow's deterministic path (a deviation, docs/prior.md).
    noise_scale: float = 1.0


@dataclass
class ActorSection:
    checkpoint: str | None = None  # an online checkpoint or run directory (ForceRFT)


@dataclass
class OperatorSection:
    kind: str = "none"  # none | scripted | spacemouse | keyboard
    # The human devices' teleoperation (systems/teleop_operator.py).
    max_speed: float = 0.05  # m/s at full deflection
    max_angular_speed: float = 0.5  # rad/s
    deadzone: float = 0.05  # of the axes' [-1, 1]


@dataclass
class ExpertSection:
    """``expert``: the scripted expert's strategy, for demonstrations and its evaluations."""

    # Plug insertion: turn the plug to the opening's yaw over the socket (hover) or in place
    # at the initial pose before any translation (start); tasks/insertion.py, TURN_AT.
    turn_at: str = "hover"
    # Plug insertion: the probability per episode that the expert skips its hover turn,
    # touches the socket top misaligned and recovers there (tasks/insertion.py, LIFT).
    skip_turn: float = 0.0
    # Plug insertion and ring-on-peg: the probability per episode that the expert misses the
    # fixture's axis on purpose, touches its top and recovers there, and by at most how far
    # (m); tasks/insertion.py, MISS_RADII.
    miss: float = 0.0
    miss_radius: float = 0.02
    # Plug insertion and ring-on-peg: where the skipped turn or the missed approach's
    # recovery is made, m above the touch (negative: pressed into the fixture's top);
    # tasks/insertion.py, RECOVER_HEIGHTS.
    recover_height: float = 0.003
    # Wiping: the order of the strokes, as sampled (listed) or the nearest one with ink next
    # (nearest); tasks/wiping.py, STROKE_ORDERS.
    stroke_order: str = "listed"
    # Wiping: from a clean stroke to the next, up and down again (lift) or pressed across
    # the board (slide); tasks/wiping.py, BETWEEN_STROKES.
    between_strokes: str = "lift"
    # Wiping: where it lifts off the clean board, at the end of its last pass (in_place) or
    # after sliding pressed to the ink region's centre (centre); tasks/wiping.py, FINISHES.
    finish: str = "in_place"
    # Wiping: stroke by stroke, with the three keys above (strokes), or in overlapping lines
    # over the whole ink region (sweeps); tasks/wiping.py, WIPES. With sweeps the scripted
    # operator corrects along the same lines (tasks/wiping_operator.py).
    wipe: str = "strokes"
    # Wiping, with wipe: sweeps: from the line and end nearer the start (nearest) or always
    # from the region's -x end of its -y line (corner); tasks/wiping_sweeps.py, SWEEP_STARTS.
    sweep_start: str = "nearest"


@dataclass
class SceneSection:
    """``scene``: what the task's initial states are drawn from, beyond the seed."""

    # Wiping: the board region (x, y extents in m, centred on the board) in which the
    # strokes are written; tasks/wiping.py, INK_REGION.
    ink_region: list[float] = field(default_factory=lambda: [0.2, 0.3])


@dataclass
class OnlineSection:
    """``online``: the fields of ``online.OnlineConfig`` but the task (a test keeps them
    equal)."""

    variant: str = "forcerft"
    budget_minutes: float = 30.0
    seed: int = 0
    first_episode_seed: int = 5000  # disjoint from demonstrations (0+) and evaluation (1000+)
    imitation_updates: int = 50
    checkpoint_every: int = 500
    checkpoint_every_episodes: int = 5


@dataclass
class EvaluationSection:
    episodes: int = 30
    first_seed: int = 1000
    jobs: int = 1


@dataclass
class Scenario:
    task: str = ""
    controller: str = "expert"
    seed: int = 0
    name: str = ""  # default: the file's stem
    station: StationSection = field(default_factory=StationSection)
    prior: PriorSection = field(default_factory=PriorSection)
    actor: ActorSection = field(default_factory=ActorSection)
    operator: OperatorSection = field(default_factory=OperatorSection)
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    expert: ExpertSection = field(default_factory=ExpertSection)
    scene: SceneSection = field(default_factory=SceneSection)
    online: OnlineSection = field(default_factory=OnlineSection)
    evaluation: EvaluationSection = field(default_factory=EvaluationSection)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


PATH_KEYS = ("prior.checkpoint", "actor.checkpoint")


# -- loading --------------------------------------------------------------------------------
def _describe(hint) -> str:
    if typing.get_origin(hint) in (typing.Union, __import__("types").UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return " or ".join(_describe(a) for a in args) + " or null"
    if typing.get_origin(hint) is list:
        return f"a list of {_describe(typing.get_args(hint)[0]).removeprefix('a ')}s"
    return {float: "a number", int: "an integer", bool: "true or false",
            str: "a string"}.get(hint, getattr(hint, "__name__", str(hint)))


def _typed(schema: type, data, defaults, where: str):
    """``data`` (a YAML mapping) merged into ``defaults`` of dataclass ``schema``, one key at
    a time through ``yaml_load_typed`` so that an error can name its key path."""
    from pydrake.common.yaml import yaml_load_typed

    if not isinstance(data, dict):
        raise ForceRFTError(f"{where or 'the top level'}: expected a mapping, got {data!r}")
    hints = typing.get_type_hints(schema)
    result = defaults
    for key, value in data.items():
        path = f"{where}.{key}" if where else str(key)
        if key not in hints:
            allowed = ", ".join(f.name for f in dataclasses.fields(schema))
            raise ForceRFTError(f"{path}: unknown key (allowed here: {allowed})")
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            result = dataclasses.replace(result, **{key: _typed(
                hint, value or {}, getattr(result, key), path)})
            continue
        try:
            result = yaml_load_typed(schema=schema, data=yaml.safe_dump({key: value}),
                                     defaults=result, allow_schema_with_no_yaml=True)
        except (RuntimeError, ValueError, TypeError):
            raise ForceRFTError(f"{path}: expected {_describe(hint)}, got {value!r}") from None
    return result


def _set(data: dict, dotted: str, value) -> None:
    keys = dotted.split(".")
    node = data
    for key in keys[:-1]:
        child = node.get(key)
        if child is None:
            child = node[key] = {}
        if not isinstance(child, dict):
            raise ForceRFTError(f"{dotted}: {key} is not a section")
        node = child
    node[keys[-1]] = value


def _get(data: dict, dotted: str):
    node = data
    for key in dotted.split("."):
        if not isinstance(node, dict) or node.get(key) is None:
            return None
        node = node[key]
    return node


def parse_override(text: str) -> tuple[str, object]:
    """``KEY.PATH=VALUE`` of ``--set``; the value is read as YAML (``3``, ``true``, ``a``)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ForceRFTError(f"--set {text!r}: expected KEY=VALUE (e.g. "
                            "station.impedance.max_force=40)")
    try:
        return key.strip(), yaml.safe_load(value)
    except yaml.YAMLError:
        raise ForceRFTError(f"--set {text!r}: the value is not YAML") from None


def load_scenario(path: str | Path, overrides: dict[str, object] | None = None) -> Scenario:
    """Parse and validate a scenario file, then apply ``overrides`` (dotted key -> value);
    every problem is one ForceRFTError line."""
    path = Path(path)
    if not path.is_file():
        raise ForceRFTError(f"scenario file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ForceRFTError(f"{path}: malformed YAML{where}") from None
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ForceRFTError(f"{path}: expected a mapping at the top level")
    # Paths in the file are the file's; on the command line, the working directory's.
    for key in PATH_KEYS:
        value = _get(data, key)
        if isinstance(value, str) and not Path(value).is_absolute():
            _set(data, key, str((path.parent / value).resolve()))
    for key, value in (overrides or {}).items():
        if key in PATH_KEYS and isinstance(value, str):
            value = str(Path(value).resolve())
        try:
            _set(data, key, value)
        except ForceRFTError as error:
            raise ForceRFTError(f"{path}: {error}") from None
    try:
        scenario = _typed(Scenario, data, Scenario(name=path.stem), "")
        validate(scenario)
    except ForceRFTError as error:
        raise ForceRFTError(f"{path}: {error}") from None
    return scenario


def default_scenario(task: str, operator: bool = False) -> Path:
    """The shipped scenario of ``task`` (``--task`` shorthand): diagrams/<task>.yaml, or
    diagrams/<task>_operator.yaml with the scripted operator (the online runs')."""
    from forcerft_drake.tasks import TASKS

    if task not in TASKS:
        raise ForceRFTError(f"unknown task {task!r} (choose from {', '.join(sorted(TASKS))})")
    return DIAGRAMS / f"{task}{'_operator' if operator else ''}.yaml"


def scenario_task(scenario):
    """The scenario's task, its expert set up as the ``expert`` section says."""
    from forcerft_drake.tasks import make_task

    task = make_task(scenario.task)
    if hasattr(task, "turn_at"):
        task.turn_at = scenario.expert.turn_at
        task.skip_turn = scenario.expert.skip_turn
    if hasattr(task, "miss"):
        task.miss = scenario.expert.miss
        task.miss_radius = scenario.expert.miss_radius
        task.recover_height = scenario.expert.recover_height
    if hasattr(task, "stroke_order"):
        task.stroke_order = scenario.expert.stroke_order
        task.between_strokes = scenario.expert.between_strokes
        task.finish = scenario.expert.finish
        task.wipe = scenario.expert.wipe
        task.sweep_start = scenario.expert.sweep_start
    if hasattr(task, "ink_region"):
        task.ink_region = tuple(scenario.scene.ink_region)
    return task


# -- validation -----------------------------------------------------------------------------
def _validate_ink_region(s: Scenario) -> None:
    from forcerft_drake.model_files import BOARD
    from forcerft_drake.tasks.whiteboard import CELL
    from forcerft_drake.tasks.wiping import INK_REGION, LONGEST_STROKE

    region = s.scene.ink_region
    if len(region) != 2:
        raise ForceRFTError(f"scene.ink_region: expected [x, y] in m, got {region!r}")
    if tuple(region) != INK_REGION and s.task != "wiping":
        raise ForceRFTError(f"scene.ink_region: only the wiping board has ink (task {s.task})")
    shortest = LONGEST_STROKE * CELL
    for axis, size, board in zip("xy", region, BOARD[:2], strict=True):
        if not shortest <= size <= board:
            raise ForceRFTError(f"scene.ink_region: {axis} must be in [{shortest:g}, "
                                f"{board:g}] m (the longest stroke, the board), got {size:g}")


def _one_of(key: str, value, choices) -> None:
    if value not in choices:
        raise ForceRFTError(f"{key}: {value!r} is not one of {', '.join(choices)}")


def _positive(key: str, value, minimum=0.0, strict=True) -> None:
    if value < minimum or (strict and value == minimum):
        relation = ">" if strict else ">="
        raise ForceRFTError(f"{key}: must be {relation} {minimum}, got {value!r}")


def validate(s: Scenario) -> None:
    """The checks beyond types: choices, ranges and what goes together."""
    from forcerft_drake.tasks import TASKS
    from forcerft_drake.tasks.insertion import LIFT, MISS_RADII, RECOVER_HEIGHTS, TURN_AT
    from forcerft_drake.tasks.wiping import BETWEEN_STROKES, FINISHES, STROKE_ORDERS, WIPES
    from forcerft_drake.tasks.wiping_sweeps import SWEEP_STARTS

    if not s.task:
        raise ForceRFTError("task: required (one of " + ", ".join(sorted(TASKS)) + ")")
    _one_of("task", s.task, sorted(TASKS))
    _one_of("controller", s.controller, ALL_CONTROLLERS)
    _one_of("expert.turn_at", s.expert.turn_at, TURN_AT)
    if s.expert.turn_at != "hover" and s.task != "plug_insertion":
        raise ForceRFTError(f"expert.turn_at: only plug insertion's expert turns the held "
                            f"object, not {s.task}'s")
    low, high = RECOVER_HEIGHTS
    if not low <= s.expert.recover_height <= high:
        raise ForceRFTError(f"expert.recover_height: must be in [{low:g}, {high:g}] m, got "
                            f"{s.expert.recover_height:g}")
    if s.expert.recover_height != LIFT and s.expert.skip_turn == 0 and s.expert.miss == 0:
        raise ForceRFTError("expert.recover_height: only the recovery of a skipped turn or a "
                            "missed approach has one (set expert.skip_turn or expert.miss "
                            "> 0)")
    if not 0.0 <= s.expert.miss <= 1.0:
        raise ForceRFTError(f"expert.miss: must be in [0, 1], got {s.expert.miss}")
    if s.expert.miss > 0 and s.task not in ("plug_insertion", "ring_on_peg"):
        raise ForceRFTError(f"expert.miss: only the insertion experts aim at an axis, not "
                            f"{s.task}'s")
    low, high = MISS_RADII
    if not low <= s.expert.miss_radius <= high:
        raise ForceRFTError(f"expert.miss_radius: must be in [{low:g}, {high:g}] m, got "
                            f"{s.expert.miss_radius:g}")
    # The wiping expert's keys: a choice each, and only the wiping task may leave the default.
    for key, choices in (("stroke_order", STROKE_ORDERS), ("between_strokes", BETWEEN_STROKES),
                         ("finish", FINISHES), ("wipe", WIPES),
                         ("sweep_start", SWEEP_STARTS)):
        value = getattr(s.expert, key)
        _one_of(f"expert.{key}", value, choices)
        if value != choices[0] and s.task != "wiping":
            raise ForceRFTError(f"expert.{key}: only the wiping expert wipes (task {s.task})")
    if s.expert.wipe == "sweeps" and (s.expert.stroke_order, s.expert.between_strokes,
                                      s.expert.finish) != ("listed", "lift", "in_place"):
        raise ForceRFTError("expert.wipe: sweeps takes no stroke_order, between_strokes or "
                            "finish (they are for wipe: strokes)")
    if s.expert.sweep_start != SWEEP_STARTS[0] and s.expert.wipe != "sweeps":
        raise ForceRFTError("expert.sweep_start: only for wipe: sweeps")
    _validate_ink_region(s)
    if not 0.0 <= s.expert.skip_turn <= 1.0:
        raise ForceRFTError(f"expert.skip_turn: must be in [0, 1], got {s.expert.skip_turn}")
    if s.expert.skip_turn > 0 and (s.task != "plug_insertion" or s.expert.turn_at != "hover"):
        raise ForceRFTError("expert.skip_turn: only plug insertion's hover turn can be "
                            "skipped (expert.turn_at: hover)")
    station = s.station
    _one_of("station.kind", station.kind, STATION_KINDS)
    if station.kind == "hardware":
        _validate_hardware(station)
    elif station.loopback:
        raise ForceRFTError("station.loopback: only a hardware station has a loopback "
                            "rehearsal (station.kind: hardware)")
    if not 0 < station.time_step <= 0.005:
        raise ForceRFTError(f"station.time_step: must be in (0, 0.005] s, got "
                            f"{station.time_step}")
    if station.contact_approximation not in (None, "sap", "lagged", "similar"):
        # The coupled, PD-driven fingers need one of the SAP-based approximations.
        raise ForceRFTError("station.contact_approximation: must be sap, lagged or similar, "
                            f"got {station.contact_approximation!r}")
    for key in ("camera_width", "camera_height"):
        if getattr(station, key) < 8:
            raise ForceRFTError(f"station.{key}: must be at least 8 px")
    impedance = station.impedance
    for key in ("translational_stiffness", "rotational_stiffness", "damping_ratio",
                "max_translation_error", "max_rotation_error", "max_force", "max_torque",
                "stop_check_period", "dynamics_period"):
        _positive(f"station.impedance.{key}", getattr(impedance, key))
    _box("station.impedance.workspace", impedance.workspace_lower, impedance.workspace_upper)
    if not 0 <= s.prior.latency <= 1.0:
        raise ForceRFTError(f"prior.latency: must be in [0, 1] s, got {s.prior.latency}")
    if not 0 <= s.prior.noise_scale <= 1.0:
        raise ForceRFTError(f"prior.noise_scale: must be in [0, 1], got {s.prior.noise_scale}")
    if s.prior.checkpoint is not None and s.controller not in PRIOR_CONTROLLERS:
        raise ForceRFTError(f"prior.checkpoint: only the {' and '.join(PRIOR_CONTROLLERS)} "
                            f"controllers use a prior, not {s.controller}")
    if s.actor.checkpoint is not None and s.controller != "force_prior":
        raise ForceRFTError("actor.checkpoint: the residual actor runs on the force_prior "
                            f"controller only, not {s.controller}")
    operator = s.operator
    _one_of("operator.kind", operator.kind, OPERATORS)
    if s.controller == TELEOP_CONTROLLER:
        if operator.kind not in HUMAN_OPERATORS:
            raise ForceRFTError(f"operator.kind: the teleop controller is driven by a human "
                                f"device ({' or '.join(HUMAN_OPERATORS)}), not "
                                f"{operator.kind}")
    elif operator.kind != "none" and s.controller not in PRIOR_CONTROLLERS:
        raise ForceRFTError(f"operator.kind: the {operator.kind} operator takes over from a "
                            f"prior controller, not {s.controller}")
    for key in ("max_speed", "max_angular_speed"):
        _positive(f"operator.{key}", getattr(operator, key))
    if not 0 <= operator.deadzone < 1:
        raise ForceRFTError(f"operator.deadzone: must be in [0, 1), got {operator.deadzone}")
    limits = s.limits
    _box("limits.workspace", limits.workspace_lower, limits.workspace_upper)
    for key in ("cone_angle", "max_translation_step", "max_rotation_step",
                "reject_translation", "reject_rotation"):
        _positive(f"limits.{key}", getattr(limits, key))
    _positive("limits.gripper_saturation", limits.gripper_saturation, strict=False)
    if not limits.gripper_min < limits.gripper_max:
        raise ForceRFTError("limits.gripper_min: must be below limits.gripper_max")
    online = s.online
    _one_of("online.variant", online.variant, VARIANTS)
    _positive("online.budget_minutes", online.budget_minutes)
    for key in ("imitation_updates", "checkpoint_every", "checkpoint_every_episodes"):
        _positive(f"online.{key}", getattr(online, key), strict=key != "imitation_updates")
    _positive("evaluation.episodes", s.evaluation.episodes)
    _positive("evaluation.jobs", s.evaluation.jobs)


def _validate_hardware(station) -> None:
    hw = station.hardware
    for key in ("collision_force", "collision_torque", "loop_period",
                "ft_timeout",
                "ft_force_range", "ft_torque_range", "tool_mass", "gripper_timeout",
                "gripper_poll_period", "camera_max_age", "camera_stale_stop",
                "loopback_camera_fps", "loopback_start_timeout", "start_tolerance",
                "start_angle_tolerance"):
        _positive(f"station.hardware.{key}", getattr(hw, key))
    if not 0 < hw.start_speed_factor <= MAX_START_SPEED_FACTOR:
        raise ForceRFTError(f"station.hardware.start_speed_factor: must be in (0, "
                            f"{MAX_START_SPEED_FACTOR:g}], got {hw.start_speed_factor:g}")
    if not 0 <= hw.realtime_priority <= 99:
        raise ForceRFTError("station.hardware.realtime_priority: must be 0 (the default "
                            f"scheduler) or a SCHED_FIFO priority 1..99, got "
                            f"{hw.realtime_priority}")
    if not 1 <= hw.ft_port <= 65535:
        raise ForceRFTError(f"station.hardware.ft_port: must be 1..65535, got {hw.ft_port}")
    if not 1 <= hw.ft_speed_ms <= 255:
        raise ForceRFTError("station.hardware.ft_speed_ms: must be 1..255 ms between samples")
    if not 0 <= hw.ft_filter <= 6:
        raise ForceRFTError("station.hardware.ft_filter: must be 0..6 (0 none, 1 500 Hz ... "
                            "6 1.5 Hz)")
    for key in ("gripper_speed", "gripper_force"):
        if not 0 <= getattr(hw, key) <= 255:
            raise ForceRFTError(f"station.hardware.{key}: must be a byte, 0..255")
    for key, size in (("ee_to_tcp", 6), ("sensor_in_tcp", 6), ("tool_com", 3),
                      ("loopback_start_offset", 6)):
        if len(getattr(hw, key)) != size:
            raise ForceRFTError(f"station.hardware.{key}: must be {size} numbers")
    if not station.loopback:
        for key in ("robot_host", "ft_host", "gripper_port"):
            if not getattr(hw, key).strip():
                raise ForceRFTError(f"station.hardware.{key}: required on a real cell")
        if station.cameras and not (hw.camera_ext_serial and hw.camera_wrist_serial):
            raise ForceRFTError("station.hardware.camera_ext_serial: both cameras' serial "
                                "numbers are required on a real cell with station.cameras "
                                "(or station.cameras: false)")


def _box(key: str, lower, upper) -> None:
    for name, corner in (("lower", lower), ("upper", upper)):
        if len(corner) != 3:
            raise ForceRFTError(f"{key}_{name}: must be 3 numbers, got {corner!r}")
    if not all(lo < hi for lo, hi in zip(lower, upper, strict=True)):
        raise ForceRFTError(f"{key}_lower: must be below {key}_upper on every axis")
