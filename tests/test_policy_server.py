"""The prior behind lerobot's async inference policy server (issue 15, item 4), on loopback.

The server is lerobot's ``PolicyServer`` with the one override that carries the wrench
(``lerobot_policy_force_smolvla.policy_server``), reached over gRPC by the MotionPrior's client
(``forcerft_drake.prior.remote``). On the same observation and noise its chunks are bit for
bit those of lerobot's in-process pipeline (preprocessor, ``predict_action_chunk``,
postprocessor) for the same checkpoint, and within the runtime's tolerance of the in-process
``PriorPolicy`` (R5's normalized relative chunk; lerobot keeps its statistics in float32, the
runtime normalizes in float64: docs/prior.md). A scenario with ``prior.server`` runs its
episode's MotionPrior through the server; a bad address is one line, exit code 2.
"""

import importlib

import numpy as np
import pytest
import torch

from forcerft_drake.cli import main
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.prior.backbone import REPO_ROOT
from forcerft_drake.prior.demo_data import IMAGE_KEYS, STATE_KEY, WRENCH_KEY, PriorStats
from forcerft_drake.prior.remote import NOISE_KEY, RemotePriorPolicy, parse_address
from forcerft_drake.prior.runtime import CAMERA_KEYS, PriorPolicy
from forcerft_drake.systems.chunk_schedule import HORIZON

PRIORS = REPO_ROOT / "models" / "priors" / "plug_insertion"
TOL = 1e-5  # normalized action units, as tests/test_prior_processors.py
# The runtime's chunk against the server's: the same float32 network reached through two
# input paths (the runtime's own batch assembly and lerobot's preprocessor), so equal only to
# rounding. Below TOL on the CPUs of earlier sessions; 1.6e-5 (force prior) and 3.5e-5
# (SmolVLA-SFT) on the AVX-512 EPYC of session 32. 1e-4 normalized is about 1 µm of target.
PATH_TOL = 1e-4


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """A ForcePolicyServer in this process on a free loopback port. lerobot opens its log file
    under logs/ of the working directory when the server module is imported, so that happens in
    a temporary directory; the server then runs from the repository root, as ``serve`` does."""
    torch.set_num_threads(1)
    with pytest.MonkeyPatch.context() as patch:
        patch.chdir(tmp_path_factory.mktemp("server"))
        module = importlib.import_module("lerobot_policy_force_smolvla.policy_server")
        patch.chdir(REPO_ROOT)
        grpc_server, port, servicer = module.start(module.ForcePolicyServerConfig(
            host="127.0.0.1", inference_latency=0.0, device="cpu"), port=0)
        yield f"127.0.0.1:{port}", servicer
        grpc_server.stop(0)


def observation(seed=0, instruction="insert the plug into the socket"):
    rng = np.random.default_rng(seed)
    return {"images": {name: rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)
                       for name in CAMERA_KEYS},
            # the roll across the ±π seam from tool-down, a pressing wrench
            "tcp_state": np.array([0.52, 0.004, 0.13, -np.pi + 0.004, 0.006, -0.008, 0.0202]),
            "wrench": np.array([0.4, -0.7, 4.0, 0.02, -0.03, 0.004]),
            "instruction": instruction}


def lerobot_in_process(servicer, obs, noise) -> np.ndarray:
    """lerobot's own path in this process, with the server's policy and pipelines: the
    observation as a lerobot robot gives it (CHW float images in [0, 1], the measured state and
    wrench, the task), preprocessor, predict_action_chunk on ``noise``, postprocessor."""
    batch = {key: torch.from_numpy(np.ascontiguousarray(
        obs["images"][camera].transpose(2, 0, 1))).float() / 255.0
        for camera, key in CAMERA_KEYS.items()}
    batch[STATE_KEY] = torch.from_numpy(obs["tcp_state"])
    batch[WRENCH_KEY] = torch.from_numpy(obs["wrench"])
    batch["task"] = obs["instruction"]
    with torch.inference_mode():
        chunk = servicer.policy.predict_action_chunk(servicer.preprocessor(batch), noise=noise)
        return servicer.postprocessor(chunk)[0].double().numpy()


@pytest.mark.parametrize("kind", ["force_prior", "smolvla_sft"])
def test_server_chunks_equal_in_process_chunks(server, kind):
    """R5 through gRPC: bit for bit lerobot's in-process chunk on the same observation and
    noise; the runtime's own chunk within TOL; and the noise sequence of an episode is the
    runtime's (the client draws it as the in-process decoder does after the same reset)."""
    address, servicer = server
    checkpoint = PRIORS / kind
    remote, local = RemotePriorPolicy(checkpoint, address), PriorPolicy(checkpoint)
    assert remote.uses_force == local.uses_force == (kind == "force_prior")
    assert remote.image_size == local.image_size
    obs = observation(instruction=local.stats.instruction)
    remote.reset(7)
    chunks = [remote(obs), remote(observation(1, local.stats.instruction))]
    assert chunks[0].shape == (HORIZON, 7) and remote.last_round_trip_s > 0
    torch.manual_seed(7)
    noise = torch.normal(mean=0.0, std=1.0, size=remote.noise_shape, dtype=torch.float32)
    physical = lerobot_in_process(servicer, obs, noise)
    assert np.array_equal(chunks[0], local.stats.action.normalize(physical))
    local.reset(7)
    expected = [local(obs), local(observation(1, local.stats.instruction))]
    for got, want in zip(chunks, expected, strict=True):
        assert np.abs(got - want).max() < PATH_TOL
    assert np.abs(chunks[0] - chunks[1]).max() > 100 * PATH_TOL  # the second is another one
    remote.close()


def test_server_uses_the_wrench(server):
    """R6 through the server: the wrench reaches the policy (lerobot's own conversion drops
    it; the force prior refuses a batch without it). A force prior whose gate is open answers
    a different wrench with a different chunk, as in process. The server's --device wins over
    the device the client asks for (this machine has no GPU)."""
    address, servicer = server
    remote = RemotePriorPolicy(PRIORS / "force_prior", address, device="cuda")
    assert servicer.device == "cpu"
    stats = PriorStats.load(PRIORS / "force_prior")
    obs = observation(instruction=stats.instruction)
    pushed = dict(obs, wrench=obs["wrench"] + np.array([0.0, 0.0, 15.0, 0.0, 0.0, 0.0]))
    remote.reset(3)
    quiet = remote(obs)
    remote.reset(3)
    loud = remote(pushed)
    local = PriorPolicy(PRIORS / "force_prior")
    local.reset(3)
    local_quiet = local(obs)
    local.reset(3)
    local_loud = local(pushed)
    assert np.abs(local_quiet - local_loud).max() > 100 * TOL  # the shipped gate is open
    # The server normalizes in float32 (lerobot's statistics), the runtime in float64; a
    # 15 N push is many wrench stds, and the 10 Euler steps carry its rounding into the chunk
    # (2.3e-5 measured on the station-backbone prior), so this comparison allows 1e-4.
    assert np.abs(loud - local_loud).max() < 10 * TOL
    assert np.abs(quiet - local_quiet).max() < TOL
    raw_keys = set(servicer.last_processed_obs.get_observation())
    assert {"fx", "tz", NOISE_KEY, "ext", "wrist", "task"} <= raw_keys
    assert set(servicer.policy.config.input_features) == {*IMAGE_KEYS, STATE_KEY, WRENCH_KEY}
    remote.close()


def test_scenario_prior_server_runs_the_motion_prior_through_it(server):
    """A scenario's prior.server: the episode's MotionPrior gets the server's client, and its
    first published chunk is the in-process episode's (within TOL)."""
    from pydrake.systems.analysis import Simulator

    from forcerft_drake.episode import build_episode
    from forcerft_drake.prior.remote import RemotePriorPolicy as Remote
    from forcerft_drake.scenario import default_scenario, load_scenario

    address, _ = server
    chunks = {}
    for name, overrides in (("local", {}), ("server", {"prior.server": address})):
        scenario = load_scenario(default_scenario("plug_insertion"),
                                 {"controller": "force_prior", **overrides})
        bundle = build_episode(scenario, 1000)
        assert isinstance(bundle.prior, Remote) == (name == "server")
        bundle.prior.reset(1000)
        simulator = Simulator(bundle.diagram)
        simulator.Initialize()
        simulator.AdvanceTo(0.15)  # the first request at t = 0, published at t_ref + 50 ms
        motion = bundle.controller.GetSubsystemByName("motion_prior")
        context = motion.GetMyContextFromRoot(simulator.get_context())
        chunks[name] = motion.GetOutputPort("chunk").Eval(context).chunk
    local, remote = chunks["local"], chunks["server"]
    assert local is not None and remote is not None
    assert local.t_ref == remote.t_ref and np.array_equal(local.request_state,
                                                                 remote.request_state)
    assert np.abs(local.actions - remote.actions).max() < TOL


def test_bad_server_address_is_one_line_exit_2(tmp_path, capsys):
    """No server at the address, or no HOST:PORT: one line, exit code 2, no output written."""
    with pytest.raises(ForceRFTError, match="not HOST:PORT"):
        parse_address("localhost")
    out = tmp_path / "run"
    assert main(["run", str(REPO_ROOT / "diagrams" / "plug_insertion.yaml"), "--out", str(out),
                 "--set", "prior.server=127.0.0.1:1", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "prior.server 127.0.0.1:1: Ready failed (UNAVAILABLE" in err
    assert not out.exists()
