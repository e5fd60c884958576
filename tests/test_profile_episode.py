"""scripts/profile_episode.py --perf: how sampled call stacks are counted to rows (issue 14)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def profile(script_module):
    return script_module("profile_episode")


def _sample(*frames: str) -> str:
    return "\n".join(f"\t    {0x1000 + i:x} {frame}+0x1e (lib.so)"
                     for i, frame in enumerate(frames))


def test_samples_go_to_the_first_row_their_stack_passes_through(profile):
    advance = "drake::systems::Simulator<double>::AdvanceTo"
    unrestricted = "drake::systems::Simulator<double>::HandleUnrestrictedUpdate"
    script = "\n\n".join([
        # the plant's step, reached through the unrestricted updates: the plant's row
        _sample("drake::geometry::internal::ClipPolygonByHalfSpace<double>",
                "drake::multibody::MultibodyPlant<double>::CalcStepUnrestricted",
                unrestricted, advance),
        _sample("malloc", "drake::multibody::MultibodyPlant<double>::CalcStepUnrestricted",
                unrestricted, advance),
        # a render that a Python system's update asked for: the renders' row
        _sample("drake::geometry::GeometryState<double>::RenderColorImage",
                "_PyEval_EvalFrameDefault", unrestricted, advance),
        _sample("_PyEval_EvalFrameDefault",
                "drake::systems::Simulator<double>::HandleDiscreteUpdate", advance),
        _sample("drake::systems::LeafSystem<double>::DoCalcNextUpdateTime", advance),
        # building the diagram, before the episode: no row
        _sample("_PyEval_EvalFrameDefault", "Py_RunMain"),
    ]) + "\n\n"
    seconds, count = profile.perf_rows(script)
    period = profile.PERF_PERIOD_NS * 1e-9
    assert count == 6
    assert seconds == pytest.approx({
        "plant discrete step": 2 * period,
        "camera rendering (the diagram thread's part)": period,
        "Python systems' updates (compiled loop included)": period,
        "the rest of the simulator": period})
