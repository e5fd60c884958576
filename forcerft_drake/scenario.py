"""Scenario files (``diagrams/*.yaml``): which task, which controller, station parameters."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from forcerft_drake.controller import PRIOR_CONTROLLERS
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.stations.impedance import ImpedanceParams
from forcerft_drake.stations.sim_station import StationConfig
from forcerft_drake.tasks import CONTROLLERS, TASKS

ALL_CONTROLLERS = (*CONTROLLERS, *PRIOR_CONTROLLERS)


@dataclass
class Scenario:
    name: str
    task: str
    controller: str = "expert"
    seed: int = 0
    station: StationConfig = field(default_factory=StationConfig)
    prior: str | None = None  # checkpoint directory (default: the shipped one of the task)
    prior_latency: float | None = None  # s of simulated inference time
    operator: str = "none"  # none | scripted (the task's corrective operator, R30)
    actor: str | None = None  # online checkpoint: ForceRFT's residual actor on the prior


def _check_keys(section: str, data: dict, allowed: set[str]) -> None:
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ForceRFTError(f"{section}: unknown key(s) {', '.join(unknown)} "
                            f"(allowed: {', '.join(sorted(allowed))})")


def _check_types(section: str, obj) -> None:
    """Each value must have the type of its field's default (ints pass for floats)."""
    defaults = type(obj)()
    for f in dataclasses.fields(obj):
        default = getattr(defaults, f.name) if f.name != "impedance" else None
        value = getattr(obj, f.name)
        if default is None or value is None:
            continue
        expected = (int, float) if isinstance(default, float) else type(default)
        if isinstance(value, bool) != isinstance(default, bool) or not isinstance(value,
                                                                                  expected):
            raise ForceRFTError(f"{section}.{f.name} must be {type(default).__name__}, "
                                f"got {value!r}")
        if isinstance(default, list) and (len(value) != len(default) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
            raise ForceRFTError(f"{section}.{f.name} must be {len(default)} numbers")


def _field_names(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def load_scenario(path: str | Path) -> Scenario:
    """Parse and validate a scenario file; every problem is one ForceRFTError line."""
    path = Path(path)
    if not path.is_file():
        raise ForceRFTError(f"scenario file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ForceRFTError(f"{path}: malformed YAML{where}") from None
    if not isinstance(data, dict):
        raise ForceRFTError(f"{path}: expected a mapping at the top level")
    _check_keys(str(path), data, {"task", "controller", "seed", "station", "prior",
                                  "prior_latency", "operator", "actor"})
    if "task" not in data:
        raise ForceRFTError(f"{path}: missing required key 'task'")
    task = data["task"]
    if task not in TASKS:
        raise ForceRFTError(
            f"{path}: unknown task {task!r} (choose from {', '.join(sorted(TASKS))})")
    controller = data.get("controller", "expert")
    if controller not in ALL_CONTROLLERS:
        raise ForceRFTError(f"{path}: unknown controller {controller!r} "
                            f"(choose from {', '.join(ALL_CONTROLLERS)})")
    prior = data.get("prior")
    if prior is not None:
        if not isinstance(prior, str):
            raise ForceRFTError(f"{path}: prior must be a checkpoint directory path")
        if controller not in PRIOR_CONTROLLERS:
            raise ForceRFTError(f"{path}: prior is only used by the "
                                f"{' and '.join(PRIOR_CONTROLLERS)} controllers")
        # Relative to the scenario file, so a scenario travels with its checkpoint.
        prior = str((path.parent / prior).resolve()) if not Path(prior).is_absolute() else prior
    latency = data.get("prior_latency")
    if latency is not None and (isinstance(latency, bool) or not isinstance(latency, int | float)
                                or not 0 <= latency <= 1.0):
        raise ForceRFTError(f"{path}: prior_latency must be a number of seconds in [0, 1]")
    seed = data.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ForceRFTError(f"{path}: seed must be an integer, got {seed!r}")
    operator = data.get("operator", "none")
    if operator not in ("none", "scripted"):
        raise ForceRFTError(f"{path}: operator must be none or scripted, got {operator!r}")
    if operator == "scripted" and controller not in PRIOR_CONTROLLERS:
        raise ForceRFTError(f"{path}: the scripted operator needs a prior controller")
    actor = data.get("actor")
    if actor is not None:
        if not isinstance(actor, str):
            raise ForceRFTError(f"{path}: actor must be an online checkpoint directory path")
        if controller != "force_prior":
            raise ForceRFTError(f"{path}: actor (a residual actor) runs on the force_prior "
                                "controller only")
        actor = str((path.parent / actor).resolve()) if not Path(actor).is_absolute() else actor
    station = data.get("station") or {}
    if not isinstance(station, dict):
        raise ForceRFTError(f"{path}: 'station' must be a mapping")
    _check_keys(f"{path}: station", station, _field_names(StationConfig))
    impedance = station.get("impedance") or {}
    if not isinstance(impedance, dict):
        raise ForceRFTError(f"{path}: 'station.impedance' must be a mapping")
    _check_keys(f"{path}: station.impedance", impedance, _field_names(ImpedanceParams))
    try:
        config = StationConfig.from_dict(station)
    except (TypeError, ValueError) as error:
        raise ForceRFTError(f"{path}: station: {error}") from None
    _check_types(f"{path}: station", config)
    _check_types(f"{path}: station.impedance", config.impedance)
    if not (0 < config.time_step <= 0.005):
        raise ForceRFTError(f"{path}: station.time_step must be in (0, 0.005] s")
    if config.contact_approximation not in (None, "sap", "lagged", "similar"):
        # The coupled, PD-driven fingers need one of the SAP-based approximations.
        raise ForceRFTError(f"{path}: station.contact_approximation must be sap, lagged or "
                            f"similar, got {config.contact_approximation!r}")
    if config.camera_width < 8 or config.camera_height < 8:
        raise ForceRFTError(f"{path}: camera size must be at least 8x8")
    return Scenario(name=path.stem, task=task, controller=controller, seed=seed,
                    station=config, prior=prior, prior_latency=latency, operator=operator,
                    actor=actor)
