"""lerobot's async inference policy server, able to serve the force prior (issue 15, item 4).

    python -m lerobot_policy_force_smolvla.policy_server --host=0.0.0.0 --port=8080 \
        [--device=cuda] [--fps=30 --inference_latency=0 --obs_queue_timeout=2]

The flags are lerobot's (``PolicyServerConfig``; ``python -m lerobot.async_inference.policy_server
--help``) plus ``--device``, the device the policy runs on whatever the client asks for (in
lerobot's protocol the client names it; the MotionPrior's client asks for cpu). The gRPC
service, the messages and the rest of the server are lerobot's: this is lerobot's
``PolicyServer`` with one method replaced. As it stands lerobot's server cannot run
``force_smolvla``:

- ``SendPolicyInstructions`` refuses any type not in ``constants.SUPPORTED_POLICIES`` (act,
  smolvla, diffusion, ...), and ``python -m lerobot.async_inference.policy_server`` never calls
  ``register_third_party_plugins``, so a plugin's type is unknown there;
- ``_predict_action_chunk`` converts the raw observation with
  ``helpers.raw_observation_to_observation``, which keeps only ``observation.state`` (built in
  float32), the images and the task (``prepare_raw_observation``): the wrench is dropped before
  the preprocessor, and the force prior's ``prepare_wrench`` fails ("batch has no
  'observation.wrench'"), which the server logs and answers with an empty message.

``ForcePolicyServer._predict_action_chunk`` does what lerobot's does (lerobot's observation
conversion, the checkpoint's preprocessor, ``predict_action_chunk``, the postprocessor, the
chunk timed like lerobot's) and also puts every vector input of the policy that lerobot's
conversion dropped (the wrench) into the observation, from the raw observation's named values
as lerobot builds the state, and the state too in float64; it passes the client's flow-matching
noise (``forcerft_drake.prior.remote.NOISE_KEY``) when there is one. Any lerobot policy the
stock server serves is served the same way (the plain SmolVLA-SFT baseline included).
"""

import os
import pickle  # nosec: lerobot's protocol pickles its messages
from concurrent import futures
from dataclasses import dataclass, field

import draccus
import grpc
import numpy as np
import torch
from lerobot.async_inference import constants
from lerobot.async_inference.configs import PolicyServerConfig
from lerobot.async_inference.helpers import raw_observation_to_observation
from lerobot.async_inference.policy_server import PolicyServer
from lerobot.configs import FeatureType
from lerobot.transport import services_pb2_grpc
from lerobot.utils.import_utils import register_third_party_plugins

import lerobot_policy_force_smolvla
from forcerft_drake.prior.backbone import REPO_ROOT
from forcerft_drake.prior.remote import NOISE_KEY

if lerobot_policy_force_smolvla.POLICY_TYPE not in constants.SUPPORTED_POLICIES:
    # The list object policy_server checks against (it imported the name, not a copy).
    constants.SUPPORTED_POLICIES.append(lerobot_policy_force_smolvla.POLICY_TYPE)


@dataclass
class ForcePolicyServerConfig(PolicyServerConfig):
    device: str | None = field(default=None, metadata={
        "help": "device the policy runs on (cpu, cuda, ...); default: the one the client asks"})


class ForcePolicyServer(PolicyServer):
    """lerobot's PolicyServer that passes the policy's every vector input and the client's
    noise (module docstring)."""

    def SendPolicyInstructions(self, request, context):  # noqa: N802 (gRPC's name)
        device = getattr(self.config, "device", None)
        if device:
            specs = pickle.loads(request.data)  # nosec: lerobot's protocol
            specs.device = device
            request = type(request)(data=pickle.dumps(specs))
        return super().SendPolicyInstructions(request, context)

    def _observation(self, raw: dict) -> dict:
        observation = raw_observation_to_observation(raw, self.lerobot_features,
                                                     self.policy_image_features)
        for key, feature in self.policy.config.input_features.items():
            spec = self.lerobot_features.get(key)
            if feature.type is FeatureType.VISUAL or spec is None or "names" not in spec:
                continue
            values = np.array([raw[name] for name in spec["names"]], dtype=np.float64)
            observation[key] = torch.from_numpy(values).unsqueeze(0)
        return observation

    def _predict_action_chunk(self, observation_t):
        raw = observation_t.get_observation()
        observation = self.preprocessor(self._observation(raw))
        self.last_processed_obs = observation_t
        noise = raw.get(NOISE_KEY)
        if noise is not None:
            noise = torch.as_tensor(np.asarray(noise), dtype=torch.float32).to(self.device)
        with torch.inference_mode():
            chunk = self.policy.predict_action_chunk(observation, noise=noise)
        if chunk.ndim != 3:
            chunk = chunk.unsqueeze(0)
        # The postprocessor (N_a^-1, to cpu) is elementwise, so the whole chunk goes at once
        # where lerobot's server loops over its actions.
        actions = self.postprocessor(chunk[:, : self.actions_per_chunk]).squeeze(0).cpu()
        return self._time_action_chunk(observation_t.get_timestamp(), list(actions),
                                       observation_t.get_timestep())


def start(config: PolicyServerConfig, port: int | None = None,
          workers: int = 4) -> tuple[grpc.Server, int, ForcePolicyServer]:
    """Start a server in this process on ``port`` (default ``config.port``; 0: any free one,
    which lerobot's config does not accept); returns it, the bound port and the servicer.
    Stop it with ``server.stop(grace)``."""
    register_third_party_plugins()
    servicer = ForcePolicyServer(config)
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=workers))
    services_pb2_grpc.add_AsyncInferenceServicer_to_server(servicer, server)
    port = server.add_insecure_port(f"{config.host}:{config.port if port is None else port}")
    server.start()
    return server, port, servicer


@draccus.wrap()
def serve(cfg: ForcePolicyServerConfig) -> None:
    # lerobot resolves a checkpoint's repository-relative backbone (config and tokenizer step)
    # against the working directory, and clients send this repository's checkpoints relative
    # to it (forcerft_drake.prior.remote.server_path).
    os.chdir(REPO_ROOT)
    server, port, servicer = start(cfg)
    servicer.logger.info(f"ForcePolicyServer started on {cfg.host}:{port}; policy types "
                         f"{', '.join(constants.SUPPORTED_POLICIES)}")
    try:
        server.wait_for_termination()
    except KeyboardInterrupt:
        server.stop(1.0)


if __name__ == "__main__":
    serve()
