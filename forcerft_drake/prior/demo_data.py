"""Demonstrations as SFT chunks (R2, R3, R5, R7): checked loading, frozen statistics and
batches of 50-step chunks relative to each frame's measured state.

The dataset is opened with lerobot's own ``LeRobotDataset`` (pyav backend) and read once:
numeric columns from its parquet table, and each episode's video frames decoded in one
sequential pass per camera (lerobot's ``decode_video_frames``). Random access per sample
would decode both videos again for every item of every one of the 10,000 updates.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from forcerft_drake.actions import ActionNormalizer, relative, state_input, to_model
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.systems.chunk_schedule import F_MODEL, HORIZON

# The feature names of demonstrations and of the prior's batches (factory.py uses these).
IMAGE_KEYS = ("observation.images.ext", "observation.images.wrist")
STATE_KEY, WRENCH_KEY, ACTION_KEY = "observation.state", "observation.wrench", "action"
# Optional: 0.0 on frames whose label is a demonstrator's deliberate noise (= demos.IMITABLE,
# a test keeps them equal). No chunk starts there; datasets without it are all imitable.
IMITABLE_KEY = "imitable"
REQUIRED_SHAPES = {STATE_KEY: (7,), WRENCH_KEY: (6,), ACTION_KEY: (7,)}
STATS_FILE = "forcerft_prior.json"
# Floors keep an axis the demonstrations hardly move from turning sensor noise into huge
# normalized inputs. The held gripper's width varies by ~0.1 mm in the demonstrations, yet
# opens by ~8 mm at a release: its state floor is a physical scale (a few % of the 85 mm
# stroke), not sensor resolution, so an open gripper reads as a few units, not ~80.
MIN_STD = {"position": 1e-4, "rotation": 1e-3, "gripper": 5e-3, "gripper_command": 1e-3,
           "force": 0.05, "torque": 0.005}
# How the state's orientation enters the prior, the actor and the critics (R2, R13, R19):
# "tool_down" = actions.state_input (wrap-safe); "absolute_rpy" = the raw RPY of priors saved
# before it existed, which read their statistics that way and stay loadable as trained.
STATE_ORIENTATIONS = ("tool_down", "absolute_rpy")


def _floored(std, floors) -> np.ndarray:
    return np.maximum(np.asarray(std, dtype=float), np.asarray(floors, dtype=float))


STATE_FLOORS = [MIN_STD["position"]] * 3 + [MIN_STD["rotation"]] * 3 + [MIN_STD["gripper"]]
ACTION_FLOORS = STATE_FLOORS[:6] + [MIN_STD["gripper_command"]]
WRENCH_FLOORS = [MIN_STD["force"]] * 3 + [MIN_STD["torque"]] * 3


@dataclass(frozen=True, eq=False)
class PriorStats:
    """The frozen demonstration statistics of one prior (R2, R3, R16)."""

    state_mean: np.ndarray
    state_std: np.ndarray
    wrench_mean: np.ndarray
    wrench_std: np.ndarray
    action: ActionNormalizer
    instruction: str
    task: str
    orientation: str = "tool_down"

    def __post_init__(self):
        if self.orientation not in STATE_ORIENTATIONS:
            raise ValueError(f"state orientation {self.orientation!r} is not one of "
                             f"{', '.join(STATE_ORIENTATIONS)}")

    def state_features(self, s) -> np.ndarray:
        """The physical state as the statistics describe it (before mean/std)."""
        s = np.asarray(s, dtype=float)
        return state_input(s) if self.orientation == "tool_down" else s

    def normalize_state(self, s) -> np.ndarray:
        """R2 on the wrap-safe state input (R13, R19 use the same)."""
        return (self.state_features(s) - self.state_mean) / self.state_std

    def normalize_wrench(self, w) -> np.ndarray:
        return (np.asarray(w, dtype=float) - self.wrench_mean) / self.wrench_std

    def to_dict(self) -> dict:
        return {"state_mean": self.state_mean.tolist(), "state_std": self.state_std.tolist(),
                "wrench_mean": self.wrench_mean.tolist(),
                "wrench_std": self.wrench_std.tolist(), "action": self.action.to_dict(),
                "instruction": self.instruction, "task": self.task,
                "state_orientation": self.orientation}

    @classmethod
    def from_dict(cls, data: dict) -> PriorStats:
        arrays = {k: np.asarray(data[k], dtype=float)
                  for k in ("state_mean", "state_std", "wrench_mean", "wrench_std")}
        return cls(**arrays, action=ActionNormalizer.from_dict(data["action"]),
                   instruction=data["instruction"], task=data["task"],
                   orientation=data.get("state_orientation", "absolute_rpy"))

    def save(self, directory: Path, extra: dict | None = None) -> None:
        from forcerft_drake.outputs import write_atomic

        write_atomic(Path(directory) / STATS_FILE,
                     json.dumps({**self.to_dict(), **(extra or {})}, indent=2))

    @classmethod
    def load(cls, directory: Path) -> PriorStats:
        path = Path(directory) / STATS_FILE
        if not path.is_file():
            raise ForceRFTError(f"{directory}: no {STATS_FILE} (not a forcerft prior "
                                "checkpoint)")
        try:
            return cls.from_dict(json.loads(path.read_text()))
        except (KeyError, ValueError, TypeError) as error:
            raise ForceRFTError(f"{path}: invalid prior statistics ({error})") from None


def open_demos(path: str | Path):
    """lerobot's LeRobotDataset over a demonstration directory, with its features checked."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path = Path(path)
    info = path / "meta" / "info.json"
    if not info.is_file():
        raise ForceRFTError(f"{path}: not a LeRobotDataset (no meta/info.json)")
    features = json.loads(info.read_text()).get("features", {})
    missing = [k for k in (*IMAGE_KEYS, *REQUIRED_SHAPES) if k not in features]
    if missing:
        raise ForceRFTError(f"{path}: dataset lacks feature(s) {', '.join(missing)}")
    for key, shape in REQUIRED_SHAPES.items():
        if tuple(features[key]["shape"]) != shape:
            raise ForceRFTError(f"{path}: feature {key} has shape "
                                f"{tuple(features[key]['shape'])}, expected {shape}")
    if round(json.loads(info.read_text()).get("fps", 0)) != round(F_MODEL):
        raise ForceRFTError(f"{path}: dataset fps must be {round(F_MODEL)} (R5)")
    try:
        return LeRobotDataset(f"forcerft/{path.name}", root=path, video_backend="pyav",
                              delta_timestamps={ACTION_KEY: [k / F_MODEL
                                                             for k in range(HORIZON)]})
    except Exception as error:  # lerobot raises many kinds for a damaged dataset
        raise ForceRFTError(f"{path}: cannot open dataset ({type(error).__name__}: "
                            f"{str(error).splitlines()[0] if str(error) else ''})") from None


# N of pressing on the fixture (the wrist wrench's f_z) that counts as contact for
# DemoChunks.finishing and DemoChunks.approaching, as the diagnostics of docs/prior.md count it.
FINISH_CONTACT_FORCE = 2.0

DEMO_SUMMARY_FILE = "forcerft_demos.json"  # = demos.DEMO_SUMMARY (a test keeps them equal)
# = corrections.CORRECTIONS_SUMMARY (a test keeps them equal)
CORRECTIONS_SUMMARY_FILE = "forcerft_corrections.json"


def dataset_task(path: str | Path) -> str:
    """The task a dataset demonstrates: its ``forcerft_demos.json`` (collect-demos writes it),
    else the dataset's ``robot_type``."""
    path = Path(path)
    task = json.loads((path / "meta" / "info.json").read_text()).get("robot_type", "")
    summary = path / DEMO_SUMMARY_FILE
    if summary.is_file():
        task = json.loads(summary.read_text()).get("task", task)
    return task


def first_correction_episode(path: str | Path) -> int | None:
    """The index of a collect-corrections dataset's first takeover episode (the expert's
    demonstrations come before it), or None for a dataset without corrections."""
    summary = Path(path) / CORRECTIONS_SUMMARY_FILE
    if not summary.is_file():
        return None
    try:
        return int(json.loads(summary.read_text())["demo_episodes"])
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ForceRFTError(f"{summary}: not a collect-corrections progress file "
                            f"({error})") from None


def dataset_statistics(path: str | Path) -> PriorStats:
    """The frozen statistics of a prior trained on the dataset at ``path`` (R2, R3), from its
    numeric columns alone (no video is decoded): what ``forcerft train-prior`` freezes, and
    what ``lerobot-train`` normalizes with (``processor_force_smolvla``)."""
    return DemoChunks(open_demos(path), decode_images=False).statistics(dataset_task(path))


class DemoChunks:
    """All frames of a demonstration dataset in memory, served as 50-step chunks."""

    def __init__(self, dataset, decode_images: bool = True):
        table = dataset.hf_dataset.with_format("numpy")
        self.states = np.asarray(table[STATE_KEY], dtype=float)
        self.wrenches = np.asarray(table[WRENCH_KEY], dtype=float)
        self.actions = np.asarray(table[ACTION_KEY], dtype=float)
        self.episode = np.asarray(table["episode_index"], dtype=int)
        self.timestamps = np.asarray(table["timestamp"], dtype=float)
        tasks = dataset.meta.tasks
        self.instruction = str(tasks.index[0]) if len(tasks) else ""
        self.size = len(self.states)
        # The frames a training chunk may start from (R7): not where the demonstrator was
        # injecting noise (demos.IMITABLE). Its state is still reached and its later
        # slots still belong to the chunks of the frames before it: a prior learns to
        # recover from the noise, not to make it.
        if IMITABLE_KEY in dataset.meta.features:
            self.imitable = np.asarray(table[IMITABLE_KEY], dtype=float).reshape(self.size) > 0.5
        else:
            self.imitable = np.ones(self.size, dtype=bool)
        self.starts = np.flatnonzero(self.imitable)
        # Last frame index of each frame's episode: chunk slots beyond it are padding.
        self.episode_end = np.empty(self.size, dtype=int)
        for ep in np.unique(self.episode):
            rows = np.flatnonzero(self.episode == ep)
            self.episode_end[rows] = rows[-1]
        self.images: dict[str, torch.Tensor] = {}
        if decode_images:
            self.images = {key: self._decode(dataset, key) for key in IMAGE_KEYS}

    def recovering(self, seconds: float) -> np.ndarray:
        """Of ``starts``, those within ``seconds`` after a frame of injected noise (not
        imitable) of the same episode: the recovery the noise was injected for."""
        noise = np.flatnonzero(~self.imitable)
        if not len(noise) or seconds <= 0:
            return np.zeros(len(self.starts), dtype=bool)
        # The last noise frame at or before each start (noise frames are never starts).
        last = np.searchsorted(noise, self.starts, side="right") - 1
        before = noise[np.maximum(last, 0)]
        return ((last >= 0) & (self.episode[before] == self.episode[self.starts])
                & (self.timestamps[self.starts] - self.timestamps[before] <= seconds + 1e-9))

    def finishing(self, seconds: float) -> np.ndarray:
        """Of ``starts``, those within ``seconds`` before their episode's last frame in contact
        (f_z > FINISH_CONTACT_FORCE; its last frame where it never touches), that frame
        included: where the demonstrator decides how to finish, such as wiping's final lift.
        Not the frames after it: their chunks are padded with the final target (lerobot's
        padding), so weighting them teaches holding still at the hover height where every
        episode starts (docs/prior.md, "Session 35")."""
        last = np.empty(self.size, dtype=int)
        for end in np.unique(self.episode_end):
            rows = np.flatnonzero(self.episode_end == end)
            touching = rows[self.wrenches[rows, 2] > FINISH_CONTACT_FORCE]
            last[rows] = touching[-1] if len(touching) else end
        until = self.timestamps[last[self.starts]] - self.timestamps[self.starts]
        return (until >= -1e-9) & (until <= seconds + 1e-9)

    def approaching(self) -> np.ndarray:
        """Of ``starts``, those at or before their episode's first frame in contact (f_z >
        FINISH_CONTACT_FORCE): the approach, the first seconds of each demonstration, where
        the demonstrator goes from its start to where it touches (wiping's start corner;
        docs/prior.md, "Session 37"). None in an episode that never touches."""
        first = np.full(self.size, -1, dtype=int)
        for end in np.unique(self.episode_end):
            rows = np.flatnonzero(self.episode_end == end)
            touching = rows[self.wrenches[rows, 2] > FINISH_CONTACT_FORCE]
            if len(touching):
                first[rows] = touching[0]
        return self.starts <= first[self.starts]

    def correcting(self, first_episode: int | None) -> np.ndarray:
        """Of ``starts``, those of the episodes from ``first_episode`` on: a collect-corrections
        dataset's takeovers (none where ``first_episode`` is None)."""
        if first_episode is None:
            return np.zeros(len(self.starts), dtype=bool)
        return self.episode[self.starts] >= first_episode

    def _decode(self, dataset, key: str) -> torch.Tensor:
        """Every frame of ``key``, in table order. Each video file is decoded once from the
        start (lerobot's per-query decoder re-seeks and costs ~100x more per frame here)."""
        import av

        decoded: dict[Path, tuple[np.ndarray, np.ndarray]] = {}
        frames = np.empty((self.size, 3, *self._frame_shape(dataset, key)), dtype=np.uint8)
        for ep in np.unique(self.episode):
            rows = np.flatnonzero(self.episode == ep)
            meta = dataset.meta.episodes[int(ep)]
            video = dataset.root / dataset.meta.get_video_file_path(int(ep), key)
            if video not in decoded:
                with av.open(str(video)) as container:
                    pictures = [(frame.time, frame.to_ndarray(format="rgb24"))
                                for frame in container.decode(video=0)]
                decoded[video] = (np.array([t for t, _ in pictures]),
                                  np.stack([p for _, p in pictures]))
            times, pictures = decoded[video]
            wanted = meta[f"videos/{key}/from_timestamp"] + self.timestamps[rows]
            nearest = np.abs(times[None, :] - wanted[:, None]).argmin(1)
            error = np.abs(times[nearest] - wanted).max()
            if error > 0.5 / F_MODEL:
                raise ForceRFTError(f"{video}: frames of episode {ep} are missing "
                                    f"(timestamp off by {error:.3f} s)")
            frames[rows] = pictures[nearest].transpose(0, 3, 1, 2)
        return torch.from_numpy(frames)

    @staticmethod
    def _frame_shape(dataset, key: str) -> tuple[int, int]:
        height, width, _ = dataset.meta.features[key]["shape"]
        return int(height), int(width)

    def chunk(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Absolute targets of the 50 slots after frame ``index`` (the last valid one
        repeated, as lerobot pads) and the padding mask."""
        slots = index + np.arange(HORIZON)
        pad = slots > self.episode_end[index]
        return self.actions[np.minimum(slots, self.episode_end[index])], pad

    def relative_chunks(self) -> np.ndarray:
        """``a ⊖ s_req`` (R3, R5) of every valid slot of every chunk, flattened."""
        out = []
        for k in range(HORIZON):
            rows = self.starts[self.starts + k <= self.episode_end[self.starts]]
            out.append(relative(self.actions[rows + k], self.states[rows]))
        return np.concatenate(out)

    def statistics(self, task: str) -> PriorStats:
        """R2, R3's frozen statistics over what training sees: the chunks' start frames
        and their slots."""
        delta = self.relative_chunks()
        states = state_input(self.states[self.starts])
        wrenches = self.wrenches[self.starts]
        return PriorStats(
            state_mean=states.mean(0),
            state_std=_floored(states.std(0), STATE_FLOORS),
            wrench_mean=wrenches.mean(0),
            wrench_std=_floored(wrenches.std(0), WRENCH_FLOORS),
            action=ActionNormalizer(delta.mean(0), _floored(delta.std(0), ACTION_FLOORS)),
            instruction=self.instruction, task=task, orientation="tool_down")

    def batch(self, indices, stats: PriorStats) -> dict:
        """The raw batch of prior.processor_force_smolvla.prepare_batch (normalized, R2/R3)."""
        actions, pads = [], []
        for i in indices:
            target, pad = self.chunk(int(i))
            actions.append(to_model(target, self.states[i], stats.action))
            pads.append(pad)
        idx = torch.as_tensor(np.asarray(indices))
        batch = {key: self.images[key][idx].float() / 255.0 for key in IMAGE_KEYS}
        batch[STATE_KEY] = torch.as_tensor(stats.normalize_state(self.states[indices]),
                                           dtype=torch.float32)
        batch[WRENCH_KEY] = torch.as_tensor(stats.normalize_wrench(self.wrenches[indices]),
                                            dtype=torch.float32)
        batch[ACTION_KEY] = torch.as_tensor(np.stack(actions), dtype=torch.float32)
        batch["action_is_pad"] = torch.as_tensor(np.stack(pads))
        batch["task"] = [stats.instruction] * len(indices)
        return batch
