"""Checkpoints that stand alone in lerobot (issue 11, item 5): the frozen statistics of R2 (state
and wrench mean/std, floored stds, on the wrap-safe state input) and R3 (N_a of the relative
actions) are saved with each prior as lerobot's own pre/post-processor pipelines.

The main check: the pipelines loaded from the checkpoint directory alone (lerobot's
``make_pre_post_processors(config, pretrained_path=dir)``) and the policy loaded by lerobot
(``get_policy_class(type).from_pretrained(dir)``) give, for the same observation and noise seed,
the chunk of the project's runtime ``PriorPolicy`` (R5). The runtime returns the normalized
relative chunk; lerobot's postprocessor returns the physical relative action (R3), whose N_a is
that chunk.

Not bit for bit: lerobot's normalizer keeps its statistics in float32 (its ``load_state_dict``
casts them), while the runtime normalizes with the float64 statistics of forcerft_prior.json.
The inputs then differ by float32 rounding (<= 2e-5 units measured on the shipped priors, whose
old 0.1 mm gripper floor is the worst case) and the chunks by < 1e-6 units on most priors; a
trained decoder can amplify that rounding over its 10 Euler steps (the session-19 plug
SmolVLA-SFT: 4e-5 units on the gripper axis, 0.35 um). AGREE bounds that; a wrong statistic
moves the chunk by more than a hundred times TOL, ten times AGREE.
"""

import json
import shutil

import numpy as np
import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
from lerobot.processor import PolicyProcessorPipeline
from safetensors.torch import load_file

import forcerft_drake.prior.sft as sft
from forcerft_drake.actions import TOOL_DOWN, state_input, wrap_angle
from forcerft_drake.outputs import CHECKPOINTS
from forcerft_drake.prior.backbone import REPO_ROOT
from forcerft_drake.prior.demo_data import (
    IMAGE_KEYS,
    STATE_KEY,
    STATS_FILE,
    WRENCH_KEY,
    DemoChunks,
    PriorStats,
)
from forcerft_drake.prior.processor_force_smolvla import (
    POSTPROCESSOR_FILE,
    PREPROCESSOR_FILE,
    lerobot_stats,
    load_prior_processors,
    make_force_smolvla_pre_post_processors,
    make_prior_processors,
)
from forcerft_drake.prior.processor_steps import ToolDownStateProcessorStep
from forcerft_drake.prior.runtime import CAMERA_KEYS, PriorPolicy
from forcerft_drake.prior.sft import SFTConfig, train_prior

TOL = 1e-5  # normalized action units: 100 TOL is what a wrong statistic must exceed
AGREE = 1e-4  # normalized action units: lerobot's chunk against the runtime's (rounding)
SEED = 1234
SHIPPED = sorted(p.parent for p in (REPO_ROOT / "models" / "priors").glob("*/*/config.json"))
INSTRUCTION = "insert the plug into the socket"


def synthetic_demos(frames_per_episode=30, episodes=2, seed=0) -> DemoChunks:
    """Demonstration chunks held in memory, as ``DemoChunks`` reads them from a dataset: the
    tool down with the roll crossing the ±π seam, so the frozen statistics are tool-down ones."""
    rng = np.random.default_rng(seed)
    size = frames_per_episode * episodes
    t = np.tile(np.arange(frames_per_episode) / 30.0, episodes)
    states = np.zeros((size, 7))
    states[:, 0] = 0.5 + 0.02 * t + rng.normal(0, 1e-3, size)
    states[:, 1] = 0.01 * np.sin(3 * t)
    states[:, 2] = 0.15 - 0.05 * t
    states[:, 3] = wrap_angle(np.pi + 0.01 * np.sin(5 * t) + rng.normal(0, 2e-3, size))
    states[:, 4:6] = rng.normal(0, 0.01, (size, 2))
    states[:, 6] = 0.02 + rng.normal(0, 1e-4, size)
    demos = DemoChunks.__new__(DemoChunks)
    demos.states = states
    demos.actions = np.roll(states, -1, axis=0) + rng.normal(0, 1e-4, (size, 7))
    demos.wrenches = rng.normal([0, 0, 3, 0, 0, 0], [1, 1, 2, 0.05, 0.05, 0.01], (size, 6))
    demos.episode = np.repeat(np.arange(episodes), frames_per_episode)
    demos.timestamps = t
    demos.instruction = INSTRUCTION
    demos.size = size
    demos.episode_end = (demos.episode + 1) * frames_per_episode - 1
    demos.imitable = np.ones(size, dtype=bool)  # no injected noise
    demos.starts = np.flatnonzero(demos.imitable)
    gen = torch.Generator().manual_seed(seed)
    demos.images = {key: torch.randint(0, 256, (size, 3, 128, 128), dtype=torch.uint8,
                                       generator=gen) for key in IMAGE_KEYS}
    return demos


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny force prior trained by ``train_prior`` itself (3 updates, a checkpoint after each
    of the first two) on synthetic chunks; its gate gets a rate of its own, so that the wrench
    reaches the chunk. Returns the prior's directory and each checkpoint's file names."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("sft")
    dataset = root / "demos"
    (dataset / "meta").mkdir(parents=True)
    (dataset / "meta" / "info.json").write_text(json.dumps({"robot_type": "plug_insertion"}))
    demos = synthetic_demos()
    listings = {}
    real_publish = sft.publish_checkpoint

    def publish(out, step, state_file, write):
        real_publish(out, step, state_file, write)
        listings[step] = sorted(p.name for p in (out / CHECKPOINTS / f"step_{step:06d}").iterdir())

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(sft, "open_demos", lambda path: path)
        patch.setattr(sft, "DemoChunks", lambda dataset: demos)
        patch.setattr(sft, "publish_checkpoint", publish)
        train_prior(dataset, root / "prior", SFTConfig(steps=3, checkpoint_every=1,
                                                       warmup_steps=1, gate_lr=0.2),
                    progress=False, log=lambda *_: None)
    return root / "prior", listings


def observation(state, seed=0):
    rng = np.random.default_rng(seed)
    return {"images": {name: rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)
                       for name in CAMERA_KEYS},
            "tcp_state": np.asarray(state, dtype=float),
            "wrench": np.array([0.4, -0.7, 4.0, 0.02, -0.03, 0.004]),
            "instruction": INSTRUCTION}


# Roll on the other side of the seam from pi: the tool-down input must see -pi + 0.004 as 0.004.
OBSERVATION = observation([0.52, 0.004, 0.13, -np.pi + 0.004, 0.006, -0.008, 0.0202])


def lerobot_batch(obs) -> dict:
    """The observation as a lerobot robot/dataset gives it: unbatched tensors, images CHW in
    [0, 1], the state and wrench as measured (float64), the task string."""
    batch = {key: torch.from_numpy(np.ascontiguousarray(
        obs["images"][camera].transpose(2, 0, 1))).float() / 255.0
        for camera, key in CAMERA_KEYS.items()}
    batch[STATE_KEY] = torch.from_numpy(obs["tcp_state"])
    batch[WRENCH_KEY] = torch.from_numpy(obs["wrench"])
    batch["task"] = obs["instruction"]
    return batch


@pytest.fixture(scope="module")
def lerobot_policies():
    """Policies loaded by lerobot alone, one per checkpoint directory (loading takes ~0.5 s)."""
    loaded = {}

    def load(directory):
        if directory not in loaded:
            config = PreTrainedConfig.from_pretrained(directory)
            loaded[directory] = get_policy_class(config.type).from_pretrained(directory,
                                                                              config=config)
        return loaded[directory]

    return load


def lerobot_chunk(policy, preprocessor, postprocessor, obs, seed=SEED) -> np.ndarray:
    torch.manual_seed(seed)  # the flow-matching noise, as PriorPolicy.reset seeds it
    with torch.inference_mode():
        out = postprocessor(policy.predict_action_chunk(preprocessor(lerobot_batch(obs))))
    assert out.shape == (1, 50, 7) and out.dtype == torch.float32
    return out[0].double().numpy()


def runtime_chunk(directory, obs, seed=SEED) -> np.ndarray:
    prior = PriorPolicy(directory)
    prior.reset(seed)
    return prior(obs)


def deviation(physical, runtime, stats: PriorStats) -> float:
    """How far lerobot's physical relative actions are from the runtime's normalized chunk, in
    normalized units (N_a, R3)."""
    return float(np.abs(stats.action.normalize(physical) - runtime).max())


def assert_same_chunk_as_runtime(directory, policy, obs):
    preprocessor, postprocessor = make_pre_post_processors(
        PreTrainedConfig.from_pretrained(directory), pretrained_path=str(directory))
    stats = PriorStats.load(directory)
    expected = runtime_chunk(directory, obs)
    actual = lerobot_chunk(policy, preprocessor, postprocessor, obs)
    assert deviation(actual, expected, stats) < AGREE
    # Also in physical units (m, rad, gripper m): AGREE stds per axis, plus float32 rounding.
    physical = stats.action.denormalize(expected)
    assert np.all(np.abs(actual - physical) <= AGREE * stats.action.std + 1e-6 * np.abs(physical))
    return preprocessor, postprocessor, expected


def test_train_prior_saves_lerobot_processors_in_every_checkpoint(trained):
    """R2, R3: every checkpoint train-prior writes holds both pipelines beside the weights."""
    directory, listings = trained
    assert sorted(listings) == [1, 2]
    for names in [*listings.values(), sorted(p.name for p in directory.iterdir())]:
        assert {PREPROCESSOR_FILE, POSTPROCESSOR_FILE, STATS_FILE, "model.safetensors"} <= set(
            names)
        assert sum(n.startswith("policy_") and n.endswith(".safetensors") for n in names) == 2
    stats = PriorStats.load(directory)
    assert stats.orientation == "tool_down" and abs(stats.state_mean[3]) < 0.05  # R2 wrap-safe


def test_lerobot_alone_gives_the_runtime_chunk(trained, lerobot_policies, monkeypatch):
    """R2, R3, R5: lerobot's processors from the directory alone and lerobot's policy give the
    runtime's chunk: the tool-down state input, state/wrench normalization and N_a included."""
    directory, _ = trained
    monkeypatch.chdir(REPO_ROOT)  # lerobot resolves the relative backbone against the cwd
    policy = lerobot_policies(directory)
    preprocessor, _, _ = assert_same_chunk_as_runtime(directory, policy, OBSERVATION)
    names = [type(step).__name__ for step in preprocessor.steps]
    assert names.count("ToolDownStateProcessorStep") == 1
    assert names.index("ToolDownStateProcessorStep") < names.index("NormalizerProcessorStep")
    # The model's inputs themselves, against the runtime's normalized batch.
    runtime = PriorPolicy(directory)
    prepared = preprocessor(lerobot_batch(OBSERVATION))
    expected = runtime.raw_batch(OBSERVATION)
    for key in (STATE_KEY, WRENCH_KEY, *IMAGE_KEYS):
        assert prepared[key].dtype == torch.float32
        torch.testing.assert_close(prepared[key], expected[key], rtol=1e-5, atol=1e-5)


def test_wrong_statistics_give_a_different_chunk(trained, lerobot_policies, monkeypatch):
    """The equality above is not vacuous: each frozen statistic, and the state transform,
    changes the chunk by far more than TOL when it is wrong."""
    directory, _ = trained
    monkeypatch.chdir(REPO_ROOT)
    policy = lerobot_policies(directory)
    config = PreTrainedConfig.from_pretrained(directory)
    stats = PriorStats.load(directory)
    expected = runtime_chunk(directory, OBSERVATION)
    right = lerobot_stats(stats, config)
    _, postprocessor = make_pre_post_processors(config, pretrained_path=str(directory))

    def scaled(key, stat, factor):
        wrong = {k: {s: v.copy() for s, v in entry.items()} for k, entry in right.items()}
        wrong[key][stat] = wrong[key][stat] * factor
        return wrong

    for key in (STATE_KEY, WRENCH_KEY):
        preprocessor, _ = make_pre_post_processors(
            config, pretrained_path=str(directory),
            preprocessor_overrides={"normalizer_processor": {"stats": scaled(key, "std", 2.0)}})
        actual = lerobot_chunk(policy, preprocessor, postprocessor, OBSERVATION)
        assert deviation(actual, expected, stats) > 100 * TOL, key
    # Without the wrap-safe input (the legacy orientation) on a tool-down prior.
    raw_state, _ = make_prior_processors(config, right, orientation="absolute_rpy")
    actual = lerobot_chunk(policy, raw_state, postprocessor, OBSERVATION)
    assert deviation(actual, expected, stats) > 100 * TOL
    # The postprocessor's N_a^-1 with the wrong action statistics.
    _, wrong_post = make_pre_post_processors(
        config, pretrained_path=str(directory),
        postprocessor_overrides={"unnormalizer_processor": {"stats": scaled("action", "mean",
                                                                            -1.0)}})
    preprocessor, _ = make_pre_post_processors(config, pretrained_path=str(directory))
    actual = lerobot_chunk(policy, preprocessor, wrong_post, OBSERVATION)
    assert deviation(actual, expected, stats) > 100 * TOL


def as_json(pipeline) -> dict:
    """A pipeline's config as its saved JSON reads back (tuples become lists)."""
    return json.loads(json.dumps(pipeline.get_config()))


def test_factory_hook_builds_the_saved_pipelines(trained, monkeypatch, tmp_path):
    """lerobot's make_pre_post_processors for a force_smolvla config (no checkpoint) reaches
    the project's hook, whose pipelines, given the checkpoint's PriorStats, are the saved ones:
    the same JSON and the same statistics tensors."""
    directory, _ = trained
    config = PreTrainedConfig.from_pretrained(directory)
    stats = PriorStats.load(directory)
    monkeypatch.chdir(tmp_path)  # the project's loader resolves the backbone itself
    loaded = load_prior_processors(directory)
    for made in (make_pre_post_processors(config, dataset_stats=stats),
                 make_force_smolvla_pre_post_processors(config, lerobot_stats(stats, config))):
        for pipeline, reloaded, name in zip(made, loaded, (PREPROCESSOR_FILE, POSTPROCESSOR_FILE),
                                            strict=True):
            assert as_json(pipeline) == json.loads((directory / name).read_text())
            assert as_json(reloaded) == as_json(pipeline)
            saved, state = reloaded.state_dict(), pipeline.state_dict()
            assert saved.keys() == state.keys() and len(saved) == 1
            for key in saved:
                assert saved[key].keys() == state[key].keys()
                assert all(torch.equal(saved[key][k], state[key][k]) for k in saved[key])


def test_tool_down_step_is_r3s_wrap_safe_input():
    """R2/R3: the step computes actions.state_input on batched tensors, in float64."""
    step = ToolDownStateProcessorStep()
    states = np.array([[0.5, 0.0, 0.1, np.pi - 0.002, 0.0, 0.1, 0.02],
                       [0.5, 0.0, 0.1, -np.pi + 0.002, 0.0, -0.1, 0.02]])
    out = step.observation({STATE_KEY: torch.from_numpy(states)})[STATE_KEY]
    assert out.dtype == torch.float64
    np.testing.assert_allclose(out.numpy()[:, 3], [-0.002, 0.002], atol=1e-12)
    assert np.array_equal(out.numpy(), state_input(states))
    assert step.get_config()["reference"] == TOOL_DOWN.tolist()
    with pytest.raises(ValueError, match="reference"):
        ToolDownStateProcessorStep(reference=[0.0] * 6)


@pytest.mark.parametrize("directory", SHIPPED, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_shipped_prior_processors_carry_its_statistics(directory):
    """The migration copied each shipped prior's frozen statistics (float32, as lerobot keeps
    them) and its orientation; nothing else in the directory changed size much (<= 15 MB)."""
    stats = PriorStats.load(directory)
    config = PreTrainedConfig.from_pretrained(directory)
    pre = json.loads((directory / PREPROCESSOR_FILE).read_text())
    names = [step["registry_name"] for step in pre["steps"]]
    assert ("forcerft_tool_down_state" in names) == (stats.orientation == "tool_down")
    expected = lerobot_stats(stats, config)
    for config_file, keys in ((PREPROCESSOR_FILE, set(expected)), (POSTPROCESSOR_FILE,
                                                                   {"action"})):
        saved = json.loads((directory / config_file).read_text())
        (state_file,) = [s["state_file"] for s in saved["steps"] if "state_file" in s]
        tensors = load_file(str(directory / state_file))
        assert {k.rsplit(".", 1)[0] for k in tensors} == keys
        for key in keys:
            for stat in ("mean", "std"):
                assert torch.equal(tensors[f"{key}.{stat}"],
                                   torch.as_tensor(expected[key][stat], dtype=torch.float32))
    assert sum(p.stat().st_size for p in directory.iterdir()) <= 15e6


@pytest.mark.parametrize("directory", SHIPPED, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_shipped_prior_in_lerobot_gives_the_runtime_chunk(directory, lerobot_policies,
                                                          monkeypatch):
    """R2, R3, R5 on the shipped priors (legacy absolute-RPY statistics): lerobot alone
    decodes the runtime's chunk; a state mean off by two stds does not (a std off by 2x moves
    the ring SFT prior's chunk by only ~1e-3: it hardly uses the state)."""
    monkeypatch.chdir(REPO_ROOT)
    policy = lerobot_policies(directory)
    obs = observation([0.53, 0.004, 0.09, np.pi - 0.003, 0.002, 0.01, 0.0205], seed=1)
    obs["instruction"] = PriorStats.load(directory).instruction
    _, postprocessor, expected = assert_same_chunk_as_runtime(directory, policy, obs)
    config = PreTrainedConfig.from_pretrained(directory)
    stats = PriorStats.load(directory)
    wrong = lerobot_stats(stats, config)
    wrong[STATE_KEY]["mean"] = wrong[STATE_KEY]["mean"] + 2.0 * wrong[STATE_KEY]["std"]
    preprocessor, _ = make_pre_post_processors(
        config, pretrained_path=str(directory),
        preprocessor_overrides={"normalizer_processor": {"stats": wrong}})
    actual = lerobot_chunk(policy, preprocessor, postprocessor, obs)
    assert deviation(actual, expected, stats) > 100 * TOL


def test_pipelines_load_with_lerobots_pipeline_class(trained, tmp_path, monkeypatch):
    """``PolicyProcessorPipeline.from_pretrained`` on a copy of the directory, elsewhere, with
    nothing but the files: the names lerobot saves, the same steps."""
    directory, _ = trained
    copy = tmp_path / "copy"
    shutil.copytree(directory, copy)
    monkeypatch.chdir(REPO_ROOT)
    pre = PolicyProcessorPipeline.from_pretrained(copy, config_filename=PREPROCESSOR_FILE)
    post = PolicyProcessorPipeline.from_pretrained(copy, config_filename=POSTPROCESSOR_FILE)
    assert pre.name == "policy_preprocessor" and post.name == "policy_postprocessor"
    assert as_json(pre) == json.loads((directory / PREPROCESSOR_FILE).read_text())
    assert as_json(post) == json.loads((directory / POSTPROCESSOR_FILE).read_text())
