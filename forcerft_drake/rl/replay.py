"""Replay from episode records (R20, R21, R24): which records are decisions, which
transitions are TD-eligible, their beta and reward, N_TD, and the human corrections.

**Record and execution validation** (``validate``), before an episode is admitted to R_pol:
- the file is complete: the reader checked the CRCs and found the footer, an outcome and the
  final segment boundary;
- decision indices run 0, 1, 2, … without gaps, and selection times strictly increase;
- every numeric field of every decision is finite, and segment ids never decrease;
- a decision's mode matches its segment: segments alternate autonomous / human, starting
  autonomous;
- every *executed* decision has a finite accepted command inside the filter's limits;
- the record ran with this run's SafetyFilter limits (its metadata), which R22 and R25
  re-apply, and every decision holds the command accepted before it (the filter's
  continuity reference at that decision).

**Agreement:** the frozen reward detector's outcome equals the operator's annotation. An
episode without a detector outcome is not admitted to R_pol.

**Decisions:** a record whose proposal the filter rejected and held is no decision (R20). It
is skipped, and the next executed decision of the same segment is the immediate successor.
That link counts as verified only if no record index is missing in between.

**Transitions:**
- beta = 1 for a verified immediate successor in the same segment;
- beta = 0 at an actual boundary, meaning the last executed autonomous decision of a segment
  that ended by takeover, task termination (success, timeout, protective stop) or reset.
  The reward there is 1 only for the terminal decision of a confirmed success, and 0 at every
  other boundary, including a takeover (R21, R23);
- a non-boundary record without a verified successor is excluded from TD (R21);
- N_TD counts the eligible transitions of admitted episodes (R27).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from forcerft_drake.actions import POSE, to_model
from forcerft_drake.records import recorded_limits
from forcerft_drake.residual_features import ACTOR_INPUT_DIM, actor_input, wrench_increment
from forcerft_drake.systems.safety_filter import (
    DEFAULT_LIMITS,
    REJECTED,
    SafetyLimits,
    is_safe,
)

BOUNDARY_CAUSES = {"takeover", "success", "timeout", "protective_stop", "reset"}
NUMERIC = ("s", "w", "dw", "b", "residual", "proposed", "accepted", "previous_accepted")


@dataclass
class Replay:
    """Autonomous TD transitions (R_pol), human corrections (R_human)."""

    z: np.ndarray  # (N, 25) normalized, masked actor inputs z_n (R13)
    bg: np.ndarray  # (N,) normalized base gripper command b_n^g (R19)
    delta: np.ndarray  # (N, 6) recorded proposals delta_prop (R18)
    reward: np.ndarray  # (N,)
    beta: np.ndarray  # (N,) 1: verified successor, 0: boundary
    next_z: np.ndarray  # (N, 25) successor inputs (zeros at boundaries)
    next_bg: np.ndarray
    next_s: np.ndarray  # (N, 7) successor measured states, to compose target commands
    next_b: np.ndarray  # (N, 6)
    next_gripper: np.ndarray  # (N,) successor base gripper command (m)
    accepted: np.ndarray  # (N, 7) command accepted at n: the continuity reference at n + 1
    previous_accepted: np.ndarray  # (N, 7) accepted at n - 1: the reference at n (R25)
    s: np.ndarray  # (N, 7) decision states, b (N, 6) and base gripper (N,) of decision n:
    b: np.ndarray  # what the actor's current proposal is composed with for the checks of
    gripper: np.ndarray  # the value term (R25)
    human_z: np.ndarray  # (M, 25)
    human_target: np.ndarray  # (M, 6) projected delta^H (R24)
    episodes: list[str] = field(default_factory=list)  # admitted to R_pol
    rejected: dict[str, str] = field(default_factory=dict)  # episode -> reason

    @property
    def n_td(self) -> int:
        return len(self.reward)


def validate(record, limits: SafetyLimits = DEFAULT_LIMITS) -> str | None:
    """The reason an episode fails record/execution validation, or None. ``limits`` are
    the run's: the R22/R25 checks use them, so a record must have run with them."""
    decisions = record.decisions
    if record.outcome is None or not record.segments:
        return "no outcome or final segment"
    recorded = recorded_limits(record)
    if recorded is None:
        return "no recorded SafetyFilter limits"
    if recorded != dataclasses.asdict(limits):
        return "recorded with other SafetyFilter limits than this run's"
    if any("previous_accepted" not in d for d in decisions):
        return "a decision lacks the command accepted before it"
    if [d["index"] for d in decisions] != list(range(len(decisions))):
        return "decision indices have gaps"
    times = [d["t_selection"] for d in decisions]
    if any(b <= a for a, b in zip(times, times[1:], strict=False)):
        return "decision times do not increase"
    segment = 0
    for d in decisions:
        if not all(np.all(np.isfinite(d[k])) for k in NUMERIC if k in d):
            return f"non-finite field in decision {d['index']}"
        if d["segment"] < segment:
            return f"segment id decreases at decision {d['index']}"
        segment = d["segment"]
        if (d["mode"] == "human") != (d["segment"] % 2 == 1):
            return f"mode {d['mode']} does not match segment {d['segment']}"
        if d["filter_outcome"] != REJECTED and not is_safe(
                np.asarray(d["accepted"]), np.asarray(d["accepted"]), limits):
            return f"executed command outside the limits at decision {d['index']}"
    return None


def agrees(record) -> bool:
    outcome = record.outcome or {}
    detector = outcome.get("detector_success")
    return detector is not None and bool(detector) == bool(outcome.get("operator_success"))


def _segment_ends(record) -> dict[int, str]:
    return {int(s["ended"]): s["cause"] for s in record.segments}


def normalized_gripper(stats, gripper: float) -> float:
    return float((gripper - stats.action.mean[6]) / stats.action.std[6])


def autonomous_transitions(record, stats, mask: str = "full") -> list[dict]:
    """The TD-eligible transitions of one episode (R20, R21, R23)."""
    ends = _segment_ends(record)
    success = record.outcome.get("terminal") == "success" and agrees(record)
    out = []
    by_segment: dict[int, list[dict]] = {}
    for d in record.decisions:
        if d["mode"] == "autonomous":
            by_segment.setdefault(d["segment"], []).append(d)
    for segment, records in by_segment.items():
        executed = [d for d in records if d["filter_outcome"] != REJECTED]
        for k, d in enumerate(executed):
            item = {"z": actor_input(stats, d["s"], d["w"], d["dw"], d["b"], mask),
                    "bg": normalized_gripper(stats, d["b_g"]),
                    "delta": np.asarray(d["residual"], float),
                    "accepted": np.asarray(d["accepted"], float),
                    "previous_accepted": np.asarray(d["previous_accepted"], float),
                    "s": np.asarray(d["s"], float), "b": np.asarray(d["b"], float),
                    "gripper": float(d["b_g"])}
            if k + 1 < len(executed):
                nxt = executed[k + 1]
                between = [r["index"] for r in records if d["index"] < r["index"] <
                           nxt["index"]]
                if nxt["index"] - d["index"] - 1 != len(between):
                    continue  # a record is missing: not verified, excluded (R21)
                item.update(reward=0.0, beta=1.0,
                            next_z=actor_input(stats, nxt["s"], nxt["w"], nxt["dw"],
                                               nxt["b"], mask),
                            next_bg=normalized_gripper(stats, nxt["b_g"]),
                            next_s=np.asarray(nxt["s"], float),
                            next_b=np.asarray(nxt["b"], float), next_gripper=nxt["b_g"])
            elif ends.get(segment) in BOUNDARY_CAUSES:
                terminal_success = success and ends[segment] == "success"
                item.update(reward=float(terminal_success), beta=0.0,
                            next_z=np.zeros(ACTOR_INPUT_DIM), next_bg=0.0,
                            next_s=np.zeros(7), next_b=np.zeros(6), next_gripper=0.0)
            else:
                continue  # the segment's end is not a verified boundary
            out.append(item)
    return out


def human_corrections(record, stats, c_res: float, mask: str = "full") -> list[dict]:
    """(z_n, projected delta^H) of every human decision (R24), with dw per R14 within the
    human segment."""
    out = []
    previous = None
    for d in record.decisions:
        if d["mode"] != "human":
            previous = None
            continue
        same = previous is not None and previous["segment"] == d["segment"]
        dw = wrench_increment(d["w"], d["t_feedback"], previous["w"] if same else None,
                              previous["t_feedback"] if same else 0.0, same)
        previous = d
        if d["filter_outcome"] == REJECTED:
            continue
        target = to_model(np.asarray(d["accepted"]), np.asarray(d["s"]), stats.action)[POSE]
        delta = target - np.asarray(d["b"], float)
        out.append({"z": actor_input(stats, d["s"], d["w"], dw, d["b"], mask),
                    "target": np.clip(delta, -c_res, c_res)})
    return out


def build_replay(records, stats, c_res: float, mask: str = "full",
                 limits: SafetyLimits = DEFAULT_LIMITS) -> Replay:
    transitions, humans, admitted, rejected = [], [], [], {}
    for record in records:
        name = str(record.path)
        problem = validate(record, limits)
        if problem is not None:
            rejected[name] = problem
            continue
        humans += human_corrections(record, stats, c_res, mask)
        if not agrees(record):
            rejected[name] = "reward detector and operator disagree (or no detector)"
            continue
        admitted.append(name)
        transitions += autonomous_transitions(record, stats, mask)

    def stack(items, key, width):
        if not items:
            return np.zeros((0, width)) if width else np.zeros(0)
        return np.stack([np.asarray(i[key], float) for i in items]).reshape(len(items), -1) \
            if width else np.array([i[key] for i in items], float)

    return Replay(
        z=stack(transitions, "z", ACTOR_INPUT_DIM), bg=stack(transitions, "bg", 0),
        delta=stack(transitions, "delta", 6), reward=stack(transitions, "reward", 0),
        beta=stack(transitions, "beta", 0), next_z=stack(transitions, "next_z", ACTOR_INPUT_DIM),
        next_bg=stack(transitions, "next_bg", 0), next_s=stack(transitions, "next_s", 7),
        next_b=stack(transitions, "next_b", 6),
        next_gripper=stack(transitions, "next_gripper", 0),
        accepted=stack(transitions, "accepted", 7),
        previous_accepted=stack(transitions, "previous_accepted", 7),
        s=stack(transitions, "s", 7),
        b=stack(transitions, "b", 6), gripper=stack(transitions, "gripper", 0),
        human_z=stack(humans, "z", ACTOR_INPUT_DIM),
        human_target=stack(humans, "target", 6), episodes=admitted, rejected=rejected)
