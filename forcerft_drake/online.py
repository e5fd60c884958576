"""The online loop of human-in-the-loop residual learning (R18-R27, R30): episodes with the scripted
operator in the loop, learning between episodes from their MCAP records, new actor weights
for the next episode.

**Budget.** It counts simulated time of data collection, as the paper's 30 minutes count
robot time (R30).

**Learning after each episode:**
- Before the critics exist, human supervision adapts the actor (R27). After every episode
  with corrections, ``imitation_updates`` actor updates are made with L_H + L_R only (lambda_Q
  has nothing to act on yet). They are counted separately and are not joint cycles.
- Once N_TD >= 1000 from >= 3 admitted episodes, the 256-update critic warm-up runs. Then
  joint cycles follow until the allowance floor(N_TD / 8) is spent, and training pauses until
  more data arrives. An empty B_TD defers the rest of the round (R27).

**Checkpoints.** Every 500 joint cycles, every 5 episodes and at the end. They hold the
networks, optimizers, schedule, counters, random generator and config. Each is written to a
temporary directory and renamed, and ``latest`` is updated atomically. ``--resume``
continues from the newest, and the records already on disk are the replay.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.rl.checkpoints import (
    CHECKPOINTS,
    VARIANTS,
    load_learner_state,
    save_learner_state,
)
from forcerft_drake.rl.learner import BATCH_ACTOR_Q, BATCH_HUMAN, BATCH_TD, Batch, Learner
from forcerft_drake.rl.replay import Replay, build_replay
from forcerft_drake.systems.safety_filter import SafetyLimits

RECORDS, METRICS = "records", "metrics.jsonl"


@dataclass
class OnlineConfig:
    task: str
    variant: str = "forcerft"
    budget_minutes: float = 30.0
    seed: int = 0
    first_episode_seed: int = 5000  # disjoint from demonstrations (0+) and evaluation (1000+)
    imitation_updates: int = 50
    checkpoint_every: int = 500  # joint cycles (R30)
    checkpoint_every_episodes: int = 5  # also, so that a crash early on loses little


def _tensor(a) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a), dtype=torch.float32)


class OnlineRun:
    """``episode_runner(seed, actor_weights, record_path, input_mask) -> EpisodeResult``
    runs one episode and finishes its record (simulation: ``simulated_runner``)."""

    def __init__(self, config: OnlineConfig, out: Path, stats, episode_runner,
                 resume: bool = False, limits: SafetyLimits | None = None):
        if config.variant not in VARIANTS:
            raise ForceRFTError(f"unknown variant {config.variant!r} "
                                f"(choose from {', '.join(VARIANTS)})")
        from forcerft_drake.actions import residual_bound

        self.config, self.out, self.stats = config, Path(out), stats
        self.runner = episode_runner
        self.variant = VARIANTS[config.variant]
        self.c_res = residual_bound(stats.action.std)
        # The SafetyFilter's limits the episodes run with: R22 and R25 re-check with them, and
        # records made with others are not admitted (replay.validate).
        self.limits = limits or SafetyLimits()
        self.learner = Learner(self.c_res, stats.action, lambda_q=self.variant["lambda_q"],
                               limits=self.limits, seed=config.seed)
        self.rng = np.random.default_rng(config.seed)
        self.counters = {"episodes": 0, "sim_seconds": 0.0, "takeovers": 0,
                         "imitation_updates": 0, "critic_updates": 0, "deferred": 0,
                         "cycles_at_last_checkpoint": 0}
        self.replay: Replay | None = None
        if not resume and self.out.exists() and any(self.out.iterdir()):
            raise ForceRFTError(f"output directory {self.out} already exists and is not "
                                "empty (use --resume to continue a run)")
        self._lock = self._acquire_lock()
        if resume:
            self._restore()
        (self.out / RECORDS).mkdir(parents=True, exist_ok=True)

    def _acquire_lock(self):
        """One process per run directory: a second one (a --resume while the first still
        runs) would interleave records and checkpoints. The kernel drops the lock when the
        holder dies, kill -9 included; ``run`` releases it when it returns or raises."""
        import fcntl

        self.out.mkdir(parents=True, exist_ok=True)
        handle = open(self.out / ".lock", "a")  # noqa: SIM115 - held for the run's life
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            raise ForceRFTError(f"{self.out} is in use by another online run") from None
        return handle

    # -- the loop ---------------------------------------------------------------------------
    def budget_left(self) -> float:
        return self.config.budget_minutes * 60.0 - self.counters["sim_seconds"]

    def run(self, progress=None) -> dict:
        try:
            while self.budget_left() > 0:
                metrics = self.episode()
                if progress is not None:
                    progress(metrics)
            self.checkpoint()
        finally:
            self._lock.close()
        return self.counters

    def episode(self) -> dict:
        k = self.counters["episodes"]
        record = self.out / RECORDS / f"episode_{k:05d}.mcap"
        result = self.runner(self.config.first_episode_seed + k,
                             self.learner.actor.state_dict(), record, self.variant["mask"])
        self.counters["episodes"] += 1
        self.counters["sim_seconds"] += float(result.duration)
        self.counters["takeovers"] += int(result.takeovers)
        self.replay = self._load_replay()
        losses = self.learn()
        metrics = {"episode": k, "seed": self.config.first_episode_seed + k,
                   "success": bool(result.success), "episode_takeovers": int(result.takeovers),
                   "duration": float(result.duration), "n_td": self.replay.n_td,
                   "admitted": len(self.replay.episodes), "human": len(self.replay.human_z),
                   "cycles": self.learner.schedule.cycles_done,
                   "allowed": self.learner.schedule.allowance(self.replay.n_td),
                   **{k2: v for k2, v in self.counters.items() if k2 != "episodes"},
                   **losses}
        with open(self.out / METRICS, "a") as handle:
            handle.write(json.dumps(metrics) + "\n")
        done = self.learner.schedule.cycles_done
        if (done - self.counters["cycles_at_last_checkpoint"] >= self.config.checkpoint_every
                or self.counters["episodes"] % self.config.checkpoint_every_episodes == 0):
            self.checkpoint()
        return metrics

    def _load_replay(self) -> Replay:
        from forcerft_drake.records import read_episodes

        records, problems = read_episodes(sorted((self.out / RECORDS).glob("*.mcap")))
        for problem in problems:
            print(f"forcerft: skipped {problem}")
        return build_replay(records, self.stats, self.c_res, self.variant["mask"],
                            self.limits)

    # -- learning ---------------------------------------------------------------------------
    def _sample(self, size: int) -> Batch:
        r = self.replay
        rows = self.rng.integers(0, r.n_td, size)
        return Batch(_tensor(np.c_[r.z[rows], r.bg[rows]]), _tensor(r.delta[rows]),
                     _tensor(r.reward[rows]), _tensor(r.beta[rows]),
                     _tensor(np.c_[r.next_z[rows], r.next_bg[rows]]), _tensor(r.next_z[rows]),
                     r.next_s[rows], r.next_b[rows], r.next_gripper[rows], r.accepted[rows])

    def _actor_step(self, use_value: bool) -> dict:
        """One actor update (R25): the value term over sampled autonomous contexts (when
        the critics train), imitation of projected human targets, regularization."""
        r = self.replay
        empty = torch.zeros(0, r.z.shape[1])
        if use_value and r.n_td:
            rows = self.rng.integers(0, r.n_td, BATCH_ACTOR_Q)
            # The proposal at n is checked against the command accepted at n - 1, the
            # filter's reference at n (R25), not against the one it accepted at n.
            value = (_tensor(np.c_[r.z[rows], r.bg[rows]]), _tensor(r.z[rows]), r.s[rows],
                     r.b[rows], r.gripper[rows], r.previous_accepted[rows])
        else:
            value = (empty, empty, np.zeros((0, 7)), np.zeros((0, 6)), np.zeros(0),
                     np.zeros((0, 7)))
        if len(r.human_z):
            rows = self.rng.integers(0, len(r.human_z), BATCH_HUMAN)
            human = (_tensor(r.human_z[rows]), _tensor(r.human_target[rows]))
        else:
            human = (empty, torch.zeros(0, 6))
        # R_reg: autonomous contexts when available, human contexts otherwise.
        if r.n_td:
            reg = _tensor(r.z[self.rng.integers(0, r.n_td, BATCH_ACTOR_Q)])
        else:
            reg = human[0]
        return self.learner.actor_update(*value, *human, reg)

    def learn(self) -> dict:
        r, schedule, out = self.replay, self.learner.schedule, {}
        if not schedule.critics_ready(r.n_td, len(r.episodes)):
            if len(r.human_z):
                for _ in range(self.config.imitation_updates):
                    out = self._actor_step(use_value=False)
                self.counters["imitation_updates"] += self.config.imitation_updates
            return out
        while True:
            step = schedule.next_step(r.n_td, len(r.episodes))
            if step == "pause":
                break
            if step in ("warmup", "critic"):
                result = self.learner.critic_update(self._sample(BATCH_TD))
                schedule.record(step, result is not None)
                if result is None:
                    self.counters["deferred"] += 1
                    break  # an empty B_TD defers the rest (R27)
                self.counters["critic_updates"] += 1
                out.update(result)
            else:
                out.update(self._actor_step(use_value=True))
                schedule.record("actor", True)
        return out

    # -- checkpoints ------------------------------------------------------------------------
    def _saved_config(self) -> dict:
        """What a checkpoint's config.json holds and a resume must match."""
        return {**asdict(self.config), "limits": asdict(self.limits)}

    def checkpoint(self) -> Path:
        name = f"cycle_{self.learner.schedule.cycles_done:07d}_ep_{self.counters['episodes']:05d}"
        target = save_learner_state(self.out / CHECKPOINTS, name, self.learner, {
            "counters": self.counters, "rng": self.rng.bit_generator.state},
            self._saved_config())
        self.counters["cycles_at_last_checkpoint"] = self.learner.schedule.cycles_done
        return target

    def _restore(self) -> None:
        state = load_learner_state(self.out / CHECKPOINTS, self.learner, self._saved_config())
        self.counters = dict(state["counters"])
        self.rng.bit_generator.state = state["rng"]
        # Records of episodes after the checkpoint are not part of its state: set aside.
        for record in sorted((self.out / RECORDS).glob("episode_*.mcap*")):
            index = int(record.name.split("_")[1].split(".")[0])
            if index >= self.counters["episodes"]:
                record.rename(record.with_name(record.name + ".after_checkpoint"))
        # Likewise their metrics lines, so that each episode appears once after a resume.
        metrics = self.out / METRICS
        if metrics.is_file():
            from forcerft_drake.outputs import write_atomic

            lines = metrics.read_text().splitlines(keepends=True)
            kept = [line for line in lines if _episode_of(line) < self.counters["episodes"]]
            if len(kept) < len(lines):
                write_atomic(metrics, "".join(kept))


def _episode_of(metrics_line: str) -> float:
    """The episode of a metrics line; inf for a line a kill cut short."""
    try:
        return json.loads(metrics_line)["episode"]
    except (ValueError, KeyError):
        return float("inf")


def simulated_runner(scenario):
    """Episodes of ``scenario`` (the force prior, its station, limits and operator) with the
    learner's current residual actor, an MCAP record each (R30)."""
    from forcerft_drake.episode import Actor, run_episode
    from forcerft_drake.scenario import scenario_task

    task = scenario_task(scenario)

    def run(seed, actor_weights, record_path, input_mask):
        result, _ = run_episode(scenario, seed, task=task, record_path=record_path,
                                actor=Actor(actor_weights, input_mask))
        return result

    return run


def copy_for_resume(run: Path, dest: Path, actors=()) -> dict | None:
    """Copy unfinished run ``run`` to ``dest`` so that ``OnlineRun(resume=True)`` on ``dest``
    goes on exactly as it would on ``run``: the newest checkpoint, the metrics and records of
    the episodes before it, and of each older checkpoint named in ``actors`` its residual
    actor alone (``export_actor``; they are the reproduction's curve points). Each record is
    copied without its camera frames and TCP poses: the replay reads neither, and a 14 s
    plug episode shrinks from 0.10 to 0.06 MB. This is how a reproduction is kept between machines
    (``reproduce --archive``) when a run outlasts a working session (R30's budget is
    simulated time, so a run continued elsewhere is the same run).

    ``dest`` is rebuilt beside itself and swapped in, and only if its own checkpoint is
    older than ``run``'s, so a copy is never replaced by a less advanced one. Returns the
    copy's counters, or None if ``run`` has no checkpoint yet (nothing to continue from)."""
    import shutil

    from forcerft_drake.outputs import write_atomic
    from forcerft_drake.records import RecordError, read_episode, write_record
    from forcerft_drake.rl.checkpoints import export_actor

    def newest(path: Path) -> tuple[str, dict] | None:
        marker = path / CHECKPOINTS / "latest"
        if not marker.is_file():
            return None
        name = marker.read_text().strip()
        state = torch.load(path / CHECKPOINTS / name / "state.pt", weights_only=False)
        return name, state.get("counters", {})

    run, dest = Path(run), Path(dest)
    found = newest(run)
    if found is None:
        return None
    name, counters = found
    episodes = counters["episodes"]
    kept = newest(dest) if dest.exists() else None
    if kept is not None and kept[1].get("episodes", -1) >= episodes:
        return kept[1]
    tmp = dest.with_name(f".{dest.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / RECORDS).mkdir(parents=True)
    shutil.copytree(run / CHECKPOINTS / name, tmp / CHECKPOINTS / name)
    (tmp / CHECKPOINTS / "latest").write_text(name)
    for actor in actors:
        if actor != name:
            export_actor(run / CHECKPOINTS / actor, tmp / CHECKPOINTS / actor)
    if (run / METRICS).is_file():
        lines = (run / METRICS).read_text().splitlines(keepends=True)
        write_atomic(tmp / METRICS, "".join(line for line in lines
                                            if _episode_of(line) < episodes))
    for k in range(episodes):
        source = run / RECORDS / f"episode_{k:05d}.mcap"
        if not source.is_file():
            continue
        try:
            record = read_episode(source)
        except RecordError:  # the run skips it (and says so); the copy keeps it as it is
            shutil.copyfile(source, tmp / RECORDS / source.name)
            continue
        write_record(tmp / RECORDS / source.name, record.decisions, record.segments,
                     record.outcome, encoded_metadata=record.metadata)
    old = dest.with_name(f".{dest.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if dest.exists():
        os.replace(dest, old)
    os.replace(tmp, dest)
    shutil.rmtree(old, ignore_errors=True)
    return counters
