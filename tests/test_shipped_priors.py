"""The shipped priors (issue 3, R8): one force prior and one SmolVLA-SFT prior per task, small
enough for the repository, loadable from any working directory, and producing a finite
50 x 7 chunk from a real station observation."""

import os

import numpy as np
import pytest

from forcerft_drake.controller import PRIOR_CONTROLLERS, PRIORS_DIR, default_prior
from forcerft_drake.stations.sim_station import SimStation, StationConfig
from forcerft_drake.tasks import TASKS, make_task

CHECKPOINTS = [(task, kind) for task in sorted(TASKS) for kind in PRIOR_CONTROLLERS
               if (default_prior(task, kind) / "model.safetensors").is_file()]


def station_observation(task, config) -> dict:
    """The prior's observation of seed 1000's initial state on a real SimStation."""
    station = SimStation(task, task.sample_initial_state(1000), config)
    context = station.CreateDefaultContext()
    station.set_initial_state(context)
    return {"tcp_state": np.array(station.GetOutputPort("tcp_state").Eval(context)),
            "wrench": np.zeros(6), "instruction": task.instruction,
            "images": {name: np.array(station.GetOutputPort(name).Eval(context).data)
                       for name in ("camera_ext", "camera_wrist")}}


def test_every_task_has_both_priors():
    """The README's main command runs the plug force prior (with its actor, below); every
    task ships both priors."""
    shipped = set(CHECKPOINTS)
    for task in TASKS:
        assert {(task, kind) for kind in PRIOR_CONTROLLERS} <= shipped


@pytest.mark.parametrize("task_name, kind", CHECKPOINTS)
def test_shipped_prior_loads_and_decodes(task_name, kind, tmp_path, monkeypatch):
    from forcerft_drake.episode import load_checked_prior

    path = default_prior(task_name, kind)
    assert (path / "model.safetensors").stat().st_size < 10e6  # aim: <= 10 MB each
    monkeypatch.chdir(tmp_path)  # relative backbone paths must not depend on the cwd
    task = make_task(task_name)
    config = StationConfig()
    prior = load_checked_prior(task, kind, config)
    observation = station_observation(task, config)
    prior.reset(0)
    chunk = prior(observation)
    assert chunk.shape == (50, 7) and np.all(np.isfinite(chunk))
    assert os.path.commonpath([PRIORS_DIR, path]) == str(PRIORS_DIR)


def test_noise_scale_one_is_smolvla_and_zero_is_the_deterministic_path():
    """prior.noise_scale (R7's sampler, docs/prior.md): 1 draws SmolVLA's own noise, so the
    chunk is bit-identical to the unscaled prior; 0 starts from x_1 = 0, the same chunk for
    every seed; a scale in between lies between them."""
    from forcerft_drake.prior.runtime import PriorPolicy

    task = make_task("plug_insertion")
    path = default_prior("plug_insertion", "force_prior")
    observation = station_observation(task, StationConfig())

    def chunk(prior, seed):
        prior.reset(seed)
        return prior(observation)

    plain, one, zero = PriorPolicy(path), PriorPolicy(path, 1.0), PriorPolicy(path, 0.0)
    np.testing.assert_array_equal(chunk(plain, 3), chunk(one, 3))
    assert not np.array_equal(chunk(plain, 3), chunk(plain, 4))
    np.testing.assert_array_equal(chunk(zero, 3), chunk(zero, 4))
    half = PriorPolicy(path, 0.5)
    spread = np.abs(chunk(half, 3) - chunk(zero, 3)).max()
    assert 0 < spread < np.abs(chunk(plain, 3) - chunk(zero, 3)).max()


ACTORS = sorted(PRIORS_DIR.parent.glob("actors/*/*/state.pt"))


def test_the_main_command_s_actor_is_shipped():
    """The README's main command runs ForceRFT on plug insertion: the force prior with the
    final residual actor of the reproduction's online run (R30, issue 13 item 6)."""
    assert PRIORS_DIR.parent / "actors" / "plug_insertion" / "forcerft" / "state.pt" in ACTORS


@pytest.mark.parametrize("path", ACTORS, ids=lambda p: f"{p.parent.parent.name}/{p.parent.name}")
def test_a_shipped_actor_is_an_actor_alone_of_its_task_and_variant(path):
    import json

    import torch

    from forcerft_drake.rl.checkpoints import VARIANTS, load_actor

    assert path.stat().st_size < 1e6
    assert set(torch.load(path, weights_only=False)) == {"actor"}
    config = json.loads((path.parent / "config.json").read_text())
    assert (config["task"], config["variant"]) == (path.parent.parent.name, path.parent.name)
    weights, mask = load_actor(path.parent)
    assert mask == VARIANTS[config["variant"]]["mask"]
    assert all(torch.isfinite(w).all() for w in weights.values())
