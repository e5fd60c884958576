"""The prior behind lerobot's async inference policy server (gRPC): the robot PC's side
(issue 15, item 4).

``RemotePriorPolicy`` is a MotionPrior policy callable like ``runtime.PriorPolicy`` (R5: a
(50, 7) chunk normalized relative to the observation's state), whose chunks come from a policy
server, so the robot PC needs no GPU. It speaks lerobot's own protocol
(``lerobot.transport.services.proto``'s ``AsyncInference`` service and the pickled messages of
``lerobot.async_inference.helpers``), exactly as lerobot's ``RobotClient`` does: ``Ready``, then
``SendPolicyInstructions`` with a ``RemotePolicyConfig``, then per chunk ``SendObservations``
with a ``TimedObservation`` (``must_go``: every request is answered) and ``GetActions``, whose
``TimedAction`` list is the postprocessor's output: the physical relative action a ⊖ s_req of R3,
which N_a turns back into the scheduler's normalized chunk (R12).

lerobot's own server cannot serve the force prior as it stands (docs/prior.md, "The async
policy server"): its ``raw_observation_to_observation`` keeps only ``observation.state``, the
images and the task (``helpers.prepare_raw_observation``), so the wrench never reaches the
policy, and ``SUPPORTED_POLICIES`` does not list third-party types. The server is therefore
lerobot's ``PolicyServer`` with one override (``lerobot_policy_force_smolvla.policy_server``,
run as ``python -m lerobot_policy_force_smolvla.policy_server``); this client sends what that
override reads: the wrench as named values beside the state's, and the flow-matching noise
(``NOISE_KEY``), drawn here from this process's torch generator as the in-process prior draws it,
so an episode stays reproducible and a chunk is bit for bit the in-process lerobot pipeline's.

The robot PC keeps the checkpoint's small JSON files (config.json, forcerft_prior.json): the
scheduler, the actor and the critics read N_a and the state statistics from them (R2, R3). The
server loads the checkpoint by the path this client sends (``server_path``): the path relative to
the repository for a checkpoint inside it (the server resolves it against its own clone), else as
given.
"""

from __future__ import annotations

import functools
import json
import pickle  # nosec: lerobot's protocol pickles its messages
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.prior.backbone import REPO_ROOT
from forcerft_drake.prior.demo_data import IMAGE_KEYS, STATE_KEY, WRENCH_KEY, PriorStats
from forcerft_drake.prior.runtime import CAMERA_KEYS, scaled_noise

# = dataset_check.STATE_NAMES / WRENCH_NAMES: the raw observation's value names, as a lerobot
# robot names its motors (lerobot's build_dataset_frame reads the state from them).
STATE_NAMES = ("x", "y", "z", "roll", "pitch", "yaw", "gripper")
WRENCH_NAMES = ("fx", "fy", "fz", "tx", "ty", "tz")
NOISE_KEY = "forcerft.noise"  # the raw observation's flow-matching noise (1, H, max_action_dim)
TASK_KEY = "task"
READY_TIMEOUT_S = 10.0
SETUP_TIMEOUT_S = 600.0  # the server loads the policy (a hub backbone may download first)
CHUNK_TIMEOUT_S = 60.0


def parse_address(address: str) -> tuple[str, int]:
    host, sep, port = str(address).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ForceRFTError(f"prior.server: {address!r} is not HOST:PORT (e.g. localhost:8080)")
    return host, int(port)


def server_path(checkpoint: Path) -> str:
    """How the server finds the checkpoint: repository-relative inside this clone (the server
    resolves it against its own), else the path as given."""
    checkpoint = Path(checkpoint).resolve()
    try:
        return str(checkpoint.relative_to(REPO_ROOT))
    except ValueError:
        return str(checkpoint)


def lerobot_features(config: dict) -> dict[str, dict]:
    """The ``RemotePolicyConfig.lerobot_features`` of a prior's config.json: dataset-style
    features (lerobot's ``hw_to_dataset_features`` layout) whose names map the raw
    observation's values to the state and wrench vectors and its images to the cameras."""
    features = {STATE_KEY: {"dtype": "float32", "shape": (len(STATE_NAMES),),
                            "names": list(STATE_NAMES)}}
    inputs = config.get("input_features", {})
    if WRENCH_KEY in inputs:
        features[WRENCH_KEY] = {"dtype": "float32", "shape": (len(WRENCH_NAMES),),
                                "names": list(WRENCH_NAMES)}
    for key in IMAGE_KEYS:
        _, height, width = inputs[key]["shape"]
        features[key] = {"dtype": "image", "shape": (height, width, 3),
                         "names": ["height", "width", "channels"]}
    return features


def raw_observation(observation: dict, instruction: str, noise: np.ndarray | None) -> dict:
    """A MotionPrior observation as a lerobot robot's raw observation: named state and wrench
    values (float64, so the roll keeps its precision at the ±π seam), (H, W, 3) uint8 images
    under the cameras' names, the task, the noise."""
    raw = {name: float(value) for name, value in zip(STATE_NAMES, observation["tcp_state"],
                                                      strict=True)}
    raw.update({name: float(value) for name, value in zip(WRENCH_NAMES, observation["wrench"],
                                                          strict=True)})
    for camera, key in CAMERA_KEYS.items():
        raw[key.removeprefix("observation.images.")] = np.ascontiguousarray(
            observation["images"][camera], dtype=np.uint8)
    raw[TASK_KEY] = observation.get("instruction") or instruction
    if noise is not None:
        raw[NOISE_KEY] = noise
    return raw


class RemotePriorPolicy:
    """``policy(observation) -> (50, 7)`` normalized relative actions (R3, R5), from the policy
    server at ``address`` (HOST:PORT) serving ``checkpoint``. Same interface as
    ``runtime.PriorPolicy``: ``checkpoint``, ``stats``, ``uses_force``, ``image_size``,
    ``reset(seed)``. ``last_round_trip_s``: the wall time of the newest chunk's two calls."""

    def __init__(self, checkpoint: str | Path, address: str, device: str = "cpu",
                 noise_scale: float = 1.0):
        import grpc
        from lerobot.async_inference.helpers import RemotePolicyConfig
        from lerobot.transport import services_pb2, services_pb2_grpc
        from lerobot.transport.utils import grpc_channel_options

        self.checkpoint = Path(checkpoint)
        self.address = address
        self.noise_scale = float(noise_scale)  # as PriorPolicy's (scenario prior.noise_scale)
        parse_address(address)
        self.stats = PriorStats.load(self.checkpoint)
        self.config = json.loads((self.checkpoint / "config.json").read_text())
        self.uses_force = self.config.get("type") == "force_smolvla"
        self.image_size = tuple(self.config["input_features"][IMAGE_KEYS[0]]["shape"][1:])
        self.chunk_size = int(self.config["chunk_size"])
        self.noise_shape = (1, self.chunk_size, int(self.config["max_action_dim"]))
        self._grpc, self._pb = grpc, services_pb2
        self._channel = grpc.insecure_channel(address, grpc_channel_options())
        self._stub = services_pb2_grpc.AsyncInferenceStub(self._channel)
        self._timestep = 0
        self._one_at_a_time = threading.Lock()
        self.last_round_trip_s = float("nan")
        setup = RemotePolicyConfig(
            policy_type=self.config["type"], pretrained_name_or_path=server_path(self.checkpoint),
            lerobot_features=lerobot_features(self.config), actions_per_chunk=self.chunk_size,
            device=device)
        self._call("Ready", services_pb2.Empty(), READY_TIMEOUT_S)
        self._call("SendPolicyInstructions", services_pb2.PolicySetup(data=pickle.dumps(setup)),
                   SETUP_TIMEOUT_S)

    def _call(self, method: str, request, timeout: float):
        try:
            return getattr(self._stub, method)(request, timeout=timeout)
        except self._grpc.RpcError as error:
            details = " ".join(str(error.details() or "").split())
            raise ForceRFTError(f"prior.server {self.address}: {method} failed "
                                f"({error.code().name}: {details})") from None

    def reset(self, seed: int) -> None:
        """Seed the decoder's noise (drawn here, sent with each observation), as
        ``PriorPolicy.reset`` seeds the in-process decoder."""
        torch.manual_seed(seed)

    def prepare(self, observation: dict) -> Callable[[], np.ndarray]:
        """Draw the chunk's noise now, in the caller's thread, and return the round trip,
        which may run in another thread (as ``PriorPolicy.prepare``)."""
        noise = scaled_noise(self.noise_scale, self.chunk_size, self.noise_shape[2])
        return functools.partial(self._round_trip, observation, noise)

    def __call__(self, observation: dict) -> np.ndarray:
        return self.prepare(observation)()

    def _round_trip(self, observation: dict, noise: torch.Tensor) -> np.ndarray:
        with self._one_at_a_time:  # the server answers one observation at a time
            return self._chunk(observation, noise)

    def _chunk(self, observation: dict, noise: torch.Tensor) -> np.ndarray:
        from lerobot.async_inference.helpers import TimedObservation
        from lerobot.transport.utils import send_bytes_in_chunks

        raw = raw_observation(observation, self.stats.instruction, noise.numpy())
        self._timestep += 1
        timed = TimedObservation(timestamp=time.time(), timestep=self._timestep, observation=raw,
                                 must_go=True)
        tick = time.perf_counter()
        self._call("SendObservations", send_bytes_in_chunks(
            pickle.dumps(timed), self._pb.Observation, silent=True), CHUNK_TIMEOUT_S)
        reply = self._call("GetActions", self._pb.Empty(), CHUNK_TIMEOUT_S)
        self.last_round_trip_s = time.perf_counter() - tick
        if not reply.data:
            raise ForceRFTError(f"prior.server {self.address}: no chunk for request "
                                f"{self._timestep} (the server's log, logs/policy_server_*.log, "
                                "says why)")
        actions = pickle.loads(reply.data)  # nosec: lerobot's protocol
        physical = torch.stack([a.get_action() for a in actions]).double().numpy()
        if physical.shape != (self.chunk_size, 7):
            raise ForceRFTError(f"prior.server {self.address}: chunk of shape {physical.shape}, "
                                f"expected ({self.chunk_size}, 7)")
        return self.stats.action.normalize(physical)

    def close(self) -> None:
        self._channel.close()


@functools.cache
def connect_prior(checkpoint: str, address: str, noise_scale: float = 1.0) -> RemotePriorPolicy:
    """One connection per checkpoint, server, noise scale and process (episodes of an
    evaluation share it; the server answers one client at a time)."""
    return RemotePriorPolicy(checkpoint, address, noise_scale=noise_scale)
