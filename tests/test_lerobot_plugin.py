"""The force prior as a lerobot citizen (issue 15, items 1 and 2).

- lerobot's plugin discovery (``register_third_party_plugins``) imports the
  ``lerobot_policy_force_smolvla`` plugin, after which lerobot's own factory loads every shipped
  prior; ``import forcerft_drake`` registers the type as well, without importing lerobot.
- ``lerobot-train --policy.type=force_smolvla`` trains on the project's LeRobotDataset v3
  (``observation.wrench``) and writes a checkpoint that ``forcerft run --prior`` accepts, with the
  model class, processors and layout of ``forcerft train-prior``.
- The batches lerobot-train feeds the policy are train-prior's (R2 state and wrench
  normalization on the wrap-safe state, R3 relative actions with N_a, R5 chunks of 50, R7's
  padding mask), so both trainers optimize the same loss on the same data.
"""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.lerobot_types import TransitionKey
from lerobot.policies.factory import make_policy as lerobot_make_policy
from lerobot.policies.factory import make_pre_post_processors
from lerobot.utils.collate import lerobot_collate_fn
from safetensors.torch import load_file
from test_init_from import _perturbed

from forcerft_drake.actions import relative, wrap_angle
from forcerft_drake.corrections import CORRECTIONS_SUMMARY
from forcerft_drake.demos import DEMO_SUMMARY
from forcerft_drake.prior.backbone import REPO_ROOT
from forcerft_drake.prior.configuration_force_smolvla import ForceSmolVLAConfig
from forcerft_drake.prior.demo_data import (
    ACTION_KEY,
    CORRECTIONS_SUMMARY_FILE,
    DEMO_SUMMARY_FILE,
    IMAGE_KEYS,
    STATE_KEY,
    STATS_FILE,
    WRENCH_KEY,
    DemoChunks,
    PriorStats,
    dataset_statistics,
    open_demos,
)
from forcerft_drake.prior.factory import load_policy, make_policy, make_prior_config, save_policy
from forcerft_drake.prior.init_from import init_from_smolvla
from forcerft_drake.prior.modeling_force_smolvla import ForceSmolVLAPolicy
from forcerft_drake.prior.processor_force_smolvla import prepare_batch
from forcerft_drake.prior.processor_steps import RelativeActionStep

SHIPPED = sorted(p.parent for p in (REPO_ROOT / "models" / "priors").glob("*/*/config.json"))
LEROBOT_TRAIN = os.path.join(os.path.dirname(sys.executable), "lerobot-train")
# lerobot keeps normalization statistics in float32 (its normalizer casts them), train-prior in
# float64: a state mean of 0.55 m is then off by up to 3e-8 m, ~1e-5 of its 3.7 mm std.
TOL = 2e-5


def run_python(code: str, timeout: int = 300) -> str:
    """``code`` in a fresh interpreter of the venv, from the repository root (the relative
    backbone of the shipped priors resolves against the working directory in lerobot)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, env=env, timeout=timeout,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_plugin_discovery_loads_every_shipped_prior():
    """Item 1: in a fresh interpreter, lerobot's plugin discovery alone registers the config,
    the policy and the processor steps (the registry holds the type before any look-up), and
    lerobot's factory loads every shipped prior: config, policy and both pipelines."""
    code = f"""
import sys
from lerobot.utils.import_utils import register_third_party_plugins
assert "forcerft_drake" not in sys.modules and "lerobot_policy_force_smolvla" not in sys.modules
register_third_party_plugins()
assert "lerobot_policy_force_smolvla" in sys.modules, "plugin not discovered: run scripts/setup.sh"
from lerobot.configs import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
assert dict.__contains__(PreTrainedConfig._choice_registry, "force_smolvla")
for directory in {[str(p) for p in SHIPPED]!r}:
    config = PreTrainedConfig.from_pretrained(directory)
    policy = get_policy_class(config.type).from_pretrained(directory, config=config)
    pre, post = make_pre_post_processors(config, pretrained_path=directory)
    print("ROW", config.type, type(policy).__name__, len(pre.steps), len(post.steps))
"""
    lines = run_python(code).split("\n")  # lerobot prints progress lines of its own
    rows = [line.split()[1:] for line in lines if line.startswith("ROW ")]
    assert len(rows) == len(SHIPPED) == 6
    kinds = {directory.name: row for directory, row in zip(SHIPPED, rows, strict=True)}
    for name, (policy_type, class_name, pre_steps, post_steps) in kinds.items():
        assert policy_type == {"force_prior": "force_smolvla", "smolvla_sft": "smolvla"}[name]
        assert class_name == {"force_prior": "ForceSmolVLAPolicy",
                              "smolvla_sft": "SmolVLAPolicy"}[name]
        assert int(pre_steps) >= 6 and int(post_steps) == 2


def test_import_forcerft_drake_registers_without_importing_lerobot():
    """Item 1: ``import forcerft_drake`` (before or after lerobot) makes lerobot find the type
    and the processor steps, and imports neither lerobot nor torch by itself (the command line
    stays fast)."""
    prior = str(SHIPPED[0].parent / "force_prior")
    load = f"""
from lerobot.configs import PreTrainedConfig
from lerobot.policies.factory import get_policy_class
from lerobot.processor import PolicyProcessorPipeline
pipeline = PolicyProcessorPipeline.from_pretrained({prior!r},
                                                   config_filename="policy_preprocessor.json")
config = PreTrainedConfig.from_pretrained({prior!r})
print("ROW", config.type, get_policy_class(config.type).__name__, len(pipeline.steps))
"""
    first = run_python("import sys\nimport forcerft_drake\n"
                       "assert 'lerobot' not in sys.modules and 'torch' not in sys.modules\n"
                       + load)
    after = run_python("import lerobot.configs, lerobot.processor\nimport forcerft_drake\n" + load)
    rows = [[line for line in out.split("\n") if line.startswith("ROW ")] for out in (first,
                                                                                  after)]
    assert rows[0] == rows[1] and rows[0][0].split()[1:3] == ["force_smolvla",
                                                              "ForceSmolVLAPolicy"]


def test_relative_action_step_is_r3():
    """R3: each slot of an absolute chunk minus the request state, RPY wrapped across the ±π
    seam, the gripper absolute; no action (inference) passes unchanged."""
    step = RelativeActionStep()
    state = torch.tensor([[0.5, 0.0, 0.1, np.pi - 0.001, 0.0, 0.2, 0.02]], dtype=torch.float32)
    chunk = state[:, None, :].repeat(1, 3, 1).double()
    chunk[0, :, 3] = torch.tensor([np.pi - 0.001, -np.pi + 0.001, -np.pi + 0.003])
    chunk[0, :, 0] += torch.tensor([0.0, 0.001, 0.002])
    out = step({TransitionKey.OBSERVATION: {STATE_KEY: state}, TransitionKey.ACTION: chunk})
    delta = out[TransitionKey.ACTION]
    assert delta.dtype == torch.float64 and delta.shape == (1, 3, 7)
    np.testing.assert_allclose(delta[0, :, 3], wrap_angle([0.0, 0.002, 0.004]), atol=2e-7)
    np.testing.assert_allclose(delta[0, :, 0], [0.0, 0.001, 0.002], atol=1e-7)
    assert torch.equal(delta[0, :, 6], chunk[0, :, 6])
    assert np.array_equal(delta.numpy(), relative(chunk.numpy(), state.double().numpy()[:, None]))
    transition = {TransitionKey.OBSERVATION: {STATE_KEY: state}}
    assert step(transition) is transition


@pytest.fixture(scope="module")
def smolvla_source(tmp_path_factory):
    """A plain SmolVLA checkpoint on the tiny backbone with lerobot's settings for a pretrained
    SmolVLA (VLM frozen, action expert trained), as lerobot/smolvla_base has them."""
    torch.set_num_threads(1)
    directory = tmp_path_factory.mktemp("smolvla") / "source"
    torch.manual_seed(5)
    config = make_prior_config(use_force=False, train_expert_only=True,
                               freeze_vision_encoder=True)
    save_policy(_perturbed(make_policy(config), 3).eval(), directory)
    return directory


def test_init_from_field_starts_like_train_prior_and_loads_without_the_source(
        smolvla_source, tmp_path, monkeypatch):
    """``--policy.init_from`` (the config field): lerobot's make_policy builds the force prior
    train-prior's --init-from builds (same tensors under the same seed, the source's network
    and freezing); its checkpoint loads through lerobot and the project with the source gone."""
    monkeypatch.chdir(REPO_ROOT)
    source = tmp_path / "source"
    shutil.copytree(smolvla_source, source)
    config = ForceSmolVLAConfig(device="cpu", init_from=str(source),
                                input_features=make_prior_config(True).input_features,
                                output_features=make_prior_config(True).output_features)
    torch.manual_seed(0)
    policy = ForceSmolVLAPolicy(config)
    torch.manual_seed(0)
    expected = init_from_smolvla(str(source), log=lambda _: None)
    assert policy.config.train_expert_only
    assert policy.config.vlm_model_name == "models/smolvlm2_tiny"
    assert policy.config.init_from == expected.config.init_from == str(source)
    mine, theirs = policy.state_dict(), expected.state_dict()
    assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)
    saved = tmp_path / "prior"
    policy.save_pretrained(saved)
    shutil.rmtree(source)
    for loaded in (ForceSmolVLAPolicy.from_pretrained(saved), load_policy(saved)):
        state = loaded.state_dict()
        assert all(torch.equal(state[k], mine[k]) for k in mine)


def lerobot_train(dataset, out, *flags) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [LEROBOT_TRAIN, "--policy.type=force_smolvla", "--dataset.repo_id=local/demos",
         f"--dataset.root={dataset}", "--dataset.video_backend=pyav", "--policy.device=cpu",
         "--policy.push_to_hub=false", "--num_workers=0", "--wandb.enable=false",
         f"--output_dir={out}", *flags],
        cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=600)


def test_lerobot_train_batches_are_train_prior_batches(plug_demos, smolvla_source, monkeypatch):
    """R2, R3, R5, R7: what lerobot-train does (its make_policy and make_pre_post_processors on
    the dataset's metadata, its dataset with the policy's delta timestamps, its collate, the
    pipeline) gives the batch train-prior trains on: normalized wrap-safe state and wrench,
    chunks of 50 relative actions normalized with N_a, padding past the episode's end, the
    same images and tokens; and the statistics are train-prior's frozen ones."""
    monkeypatch.chdir(REPO_ROOT)
    meta = LeRobotDatasetMetadata("local/demos", root=plug_demos)
    config = ForceSmolVLAConfig(device="cpu", init_from=str(smolvla_source))
    policy = lerobot_make_policy(config, ds_meta=meta)
    preprocessor, _ = make_pre_post_processors(config, dataset_stats=meta.stats)
    dataset = LeRobotDataset("local/demos", root=plug_demos, video_backend="pyav",
                             delta_timestamps=resolve_delta_timestamps(config, meta))
    indices = [0, 120, len(dataset) - 20, len(dataset) - 1]  # the last two chunks are padded
    batch = preprocessor(lerobot_collate_fn([dataset[i] for i in indices]))
    stats = dataset_statistics(plug_demos)
    assert json.dumps(config._forcerft_prior_stats.to_dict()) == json.dumps(stats.to_dict())
    expected = prepare_batch(policy, DemoChunks(open_demos(plug_demos)).batch(
        np.array(indices), stats))
    for key in (STATE_KEY, WRENCH_KEY):
        assert batch[key].shape == (4, 1, expected[key].shape[1])  # SmolVLA's one obs. step
        torch.testing.assert_close(batch[key][:, -1], expected[key], rtol=0, atol=TOL)
    torch.testing.assert_close(batch[ACTION_KEY], expected[ACTION_KEY], rtol=0, atol=TOL)
    assert torch.equal(batch["action_is_pad"], expected["action_is_pad"])
    assert batch["action_is_pad"][-1].sum() == 49 and not batch["action_is_pad"][0].any()
    for key in (*IMAGE_KEYS, "observation.language.tokens",
                "observation.language.attention_mask"):
        assert torch.equal(batch[key], expected[key]), key


def test_lerobot_train_writes_the_checkpoint_train_prior_writes(plug_demos, smolvla_source,
                                                                tmp_path):
    """Item 2: two updates of ``lerobot-train --policy.type=force_smolvla
    --policy.init_from=SMOLVLA`` with R7's schedule flags on the project's demonstrations. The
    checkpoint passes ``forcerft run --prior``'s checks (load_checked_prior) and decodes a chunk,
    and is train-prior's: the same files but lerobot's train_config.json, the same config,
    pipelines and frozen statistics (R2, R3), the same model class."""
    from forcerft_drake.episode import load_checked_prior
    from forcerft_drake.prior.sft import SFTConfig, train_prior
    from forcerft_drake.scenario import Scenario
    from forcerft_drake.tasks import make_task

    done = lerobot_train(plug_demos, tmp_path / "lerobot", f"--policy.init_from={smolvla_source}",
                         "--batch_size=4", "--steps=2", "--save_freq=2",
                         "--policy.scheduler_warmup_steps=500",
                         "--policy.scheduler_decay_steps=10000")
    assert done.returncode == 0, (done.stdout + done.stderr)[-3000:]
    checkpoint = tmp_path / "lerobot" / "checkpoints" / "000002" / "pretrained_model"
    scenario = Scenario(task="plug_insertion")
    prior = load_checked_prior(make_task("plug_insertion"), "force_prior", scenario.station,
                               checkpoint)
    assert type(prior.policy) is ForceSmolVLAPolicy and prior.stats.task == "plug_insertion"
    rng = np.random.default_rng(0)
    observation = {"images": {name: rng.integers(0, 256, (128, 128, 3), dtype=np.uint8)
                              for name in ("camera_ext", "camera_wrist")},
                   "tcp_state": np.array([0.55, 0.0, 0.1, np.pi, 0.0, 0.0, 0.02]),
                   "wrench": np.zeros(6), "instruction": prior.stats.instruction}
    prior.reset(0)
    assert np.all(np.isfinite(prior(observation))) and prior(observation).shape == (50, 7)

    reference = tmp_path / "train_prior"
    torch.manual_seed(0)
    train_prior(plug_demos, reference, SFTConfig(steps=2, init_from=str(smolvla_source)),
                progress=False, log=lambda _: None)
    names = {p.name for p in checkpoint.iterdir()}
    assert names - {p.name for p in reference.iterdir()} == {"train_config.json"}
    assert {p.name for p in reference.iterdir()} <= names
    for name in ("config.json", "policy_preprocessor.json", "policy_postprocessor.json"):
        assert json.loads((checkpoint / name).read_text()) == json.loads(
            (reference / name).read_text()), name
    # The same statistics; lerobot-train's are saved in float64, because lerobot's normalizer
    # re-creates its tensors in the dtype of the data it last normalized (RelativeActionStep's
    # float64 actions), train-prior's in float32 (saved before any use).
    for state_file in checkpoint.glob("policy_*processor_step_*.safetensors"):
        mine, theirs = load_file(str(state_file)), load_file(str(reference / state_file.name))
        assert mine.keys() == theirs.keys() and all(torch.equal(mine[k].float(), theirs[k])
                                                    for k in mine)
    assert PriorStats.load(checkpoint).to_dict() == PriorStats.load(reference).to_dict()
    saved = json.loads((checkpoint / STATS_FILE).read_text())
    assert saved["use_force"] is True and saved["training"]["trainer"] == "lerobot-train"


def test_demo_summary_name_is_the_writers():
    assert DEMO_SUMMARY_FILE == DEMO_SUMMARY
    assert CORRECTIONS_SUMMARY_FILE == CORRECTIONS_SUMMARY
