"""Summarize a `forcerft online` run (issue 5): episodes, takeovers, N_TD, cycles, successes
during collection, and how far the learned residual actor moved from zero.

    .venv/bin/python scripts/online_report.py RUN_DIR [--plot FILE.png]

Actor diagnostics, over the run's own replay: the mean |pi(z)| / c_res of the final actor on
autonomous and on human contexts, the mean |delta_H~| / c_res of the projected human targets,
the share of human targets at the bound, and L_H of the final actor against zero's.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch


def critic_report(run: Path, replay, actor, c_res: float, lambda_q: float,
                  samples: int = 2000) -> None:
    """How much the final critics say about the residual: the per-sample gradient of the
    value term (R25, the variant's lambda_Q; residual imitation has none) at the actor's
    proposals against the imitation term's, and how much Q_min changes across the
    residual's range on each axis."""
    from forcerft_drake.rl.checkpoints import CHECKPOINTS
    from forcerft_drake.rl.learner import LAMBDA_H
    from forcerft_drake.rl.networks import Critic

    latest = run / CHECKPOINTS / (run / CHECKPOINTS / "latest").read_text().strip()
    state = torch.load(latest / "state.pt", weights_only=False, map_location="cpu")
    critics = torch.nn.ModuleList([Critic(), Critic()])
    critics.load_state_dict(state["critics"])
    if replay.n_td == 0 or len(replay.human_z) == 0:
        return
    rng = np.random.default_rng(0)
    rows = rng.integers(0, replay.n_td, samples)
    xi = torch.as_tensor(np.c_[replay.z[rows], replay.bg[rows]], dtype=torch.float32)
    with torch.no_grad():
        proposal = actor(torch.as_tensor(replay.z[rows], dtype=torch.float32))

    def q_min(delta):
        return torch.min(critics[0](xi, delta), critics[1](xi, delta))

    delta = proposal.clone().requires_grad_(True)
    (-lambda_q * q_min(delta)).sum().backward()
    h = rng.integers(0, len(replay.human_z), samples)
    with torch.no_grad():
        human = actor(torch.as_tensor(replay.human_z[h], dtype=torch.float32))
    imitation = LAMBDA_H * 2 / 6 * (human - torch.as_tensor(replay.human_target[h],
                                                             dtype=torch.float32))
    with torch.no_grad():
        q = q_min(proposal)
        spread = [float((q_min(proposal + c_res * e) - q_min(proposal - c_res * e)).abs()
                        .mean()) for e in torch.eye(6)]
    print(f"per-sample |dL/dpi|: value term (lambda_Q = {lambda_q}) median "
          f"{delta.grad.norm(dim=1).median():.4f}, imitation median "
          f"{imitation.norm(dim=1).median():.4f}")
    print(f"Q_min over autonomous contexts: mean {q.mean():.4f}, std {q.std():.4f}; mean "
          f"|Q(pi + c_res e_k) - Q(pi - c_res e_k)| per axis "
          f"{' '.join(f'{v:.4f}' for v in spread)}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--plot", type=Path, help="write a PNG of the metrics")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from forcerft_drake.actions import residual_bound
    from forcerft_drake.controller import resolve_prior
    from forcerft_drake.online import METRICS, RECORDS
    from forcerft_drake.prior.demo_data import PriorStats
    from forcerft_drake.records import read_episodes
    from forcerft_drake.residual_policy import ResidualPolicyNet
    from forcerft_drake.rl.checkpoints import VARIANTS, load_actor
    from forcerft_drake.rl.replay import build_replay

    metrics_path = args.run / METRICS
    if not metrics_path.is_file():
        print(f"online_report: {metrics_path} not found", file=sys.stderr)
        return 2
    rows = [json.loads(line) for line in metrics_path.read_text().splitlines()]
    last = rows[-1]
    # "takeovers" is the running total; per episode it is "episode_takeovers" (older runs:
    # the difference of the totals).
    totals = [r["takeovers"] for r in rows]
    per_episode = [r.get("episode_takeovers", t - p) for r, t, p in
                   zip(rows, totals, [0, *totals[:-1]], strict=True)]
    successes = sum(r["success"] for r in rows)
    alone = sum(r["success"] and k == 0 for r, k in zip(rows, per_episode, strict=True))
    print(f"episodes {len(rows)}, simulated {last['sim_seconds']:.0f} s, takeovers "
          f"{totals[-1]} (per episode: median {np.median(per_episode):.0f}, max "
          f"{max(per_episode)}; episodes with none: {per_episode.count(0)})")
    print(f"completed {successes}/{len(rows)} (without a takeover: {alone})")
    print(f"N_TD {last['n_td']} from {last['admitted']} admitted episodes, human corrections "
          f"{last['human']}")
    print(f"joint cycles {last['cycles']} of {last['allowed']} allowed, critic updates "
          f"{last['critic_updates']} (warm-up included), imitation-only actor updates "
          f"{last['imitation_updates']}, deferred {last['deferred']}")

    config = json.loads(next((args.run / "checkpoints").glob("*/config.json")).read_text())
    stats = PriorStats.load(resolve_prior(config["task"], "force_prior", None))
    c_res = residual_bound(stats.action.std)
    mask = VARIANTS[config["variant"]]["mask"]
    weights, _ = load_actor(args.run)
    actor = ResidualPolicyNet(c_res)
    actor.load_state_dict(weights)
    records, _ = read_episodes(sorted((args.run / RECORDS).glob("*.mcap")))
    replay = build_replay(records, stats, c_res, mask)
    with torch.no_grad():
        auto = actor(torch.as_tensor(replay.z, dtype=torch.float32)).numpy()
        human = actor(torch.as_tensor(replay.human_z, dtype=torch.float32)).numpy()
    target = replay.human_target
    reasons = {}
    for reason in replay.rejected.values():
        reasons[reason] = reasons.get(reason, 0) + 1
    print(f"not admitted to R_pol: {len(replay.rejected)} "
          + ", ".join(f"{n} x {r}" for r, n in sorted(reasons.items())))
    print(f"c_res {c_res:.3f} (normalized units)")
    print(f"final actor: mean |pi(z)|/c_res {np.abs(auto).mean() / c_res:.4f} (autonomous), "
          f"{np.abs(human).mean() / c_res:.4f} (human contexts)")
    print(f"human targets: mean |delta_H|/c_res {np.abs(target).mean() / c_res:.3f}, at the "
          f"bound {np.mean(np.isclose(np.abs(target), c_res)):.0%}")
    print(f"L_H: zero actor {np.mean(np.sum(target ** 2, -1)) / 6:.5f}, final actor "
          f"{np.mean(np.sum((human - target) ** 2, -1)) / 6:.5f}")
    critic_report(args.run, replay, actor, c_res, VARIANTS[config["variant"]]["lambda_q"])
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
        episodes = [r["episode"] for r in rows]
        for ax, keys in zip(axes.flat, (("n_td", "allowed", "cycles"), ("takeovers", "human"),
                                        ("critic_loss",), ("L_H", "L_V", "L_R")),
                            strict=True):
            for key in keys:
                ax.plot(episodes, [r.get(key, np.nan) for r in rows], label=key)
            ax.legend()
        for ax in axes[1]:
            ax.set_xlabel("episode")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=100)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
