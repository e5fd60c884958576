"""How much does a force prior use the wrench? (issue 3: "if force does not help, find out
why").

    .venv/bin/python scripts/force_sensitivity.py CHECKPOINT DATASET [--frames 200]

For demonstration frames (half of them in contact, |F| > 2 N), decodes each chunk twice with
the same noise: once with the recorded wrench and once with the wrench replaced by its
demonstration mean (normalized zero). Prints the gate tanh(alpha) of the cross-attention
(R6), the mean change of the chunk (normalized action units and mm of the first slot's
target), and, for scale, how far the prior's chunk is from the demonstrated one.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from forcerft_drake.prior.demo_data import WRENCH_KEY, DemoChunks, open_demos
from forcerft_drake.prior.processor_force_smolvla import prepare_batch
from forcerft_drake.prior.runtime import PriorPolicy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("dataset")
    parser.add_argument("--frames", type=int, default=200)
    args = parser.parse_args()
    torch.set_num_threads(1)
    prior = PriorPolicy(args.checkpoint)
    if not prior.uses_force:
        raise SystemExit(f"{args.checkpoint} is not a force prior")
    demos = DemoChunks(open_demos(args.dataset))
    stats = prior.stats
    force = np.linalg.norm(demos.wrenches[:, :3], axis=1)
    rng = np.random.default_rng(0)
    contact = np.flatnonzero(force > 2.0)
    free = np.flatnonzero(force <= 2.0)
    half = args.frames // 2
    picks = np.r_[rng.choice(contact, min(half, len(contact)), replace=False),
                  rng.choice(free, min(half, len(free)), replace=False)]
    gate = float(torch.tanh(prior.policy.model.force_cross_attention.alpha).item())
    changes, change_mm, errors = [], [], []
    for index in picks:
        batch = demos.batch([index], stats)
        noise = torch.randn(1, prior.policy.config.chunk_size,
                            prior.policy.config.max_action_dim)
        outputs = []
        for wrench in (batch[WRENCH_KEY], torch.zeros_like(batch[WRENCH_KEY])):
            with torch.inference_mode():
                chunk = prior.policy.predict_action_chunk(
                    prepare_batch(prior.policy, {**batch, WRENCH_KEY: wrench}), noise=noise)
            outputs.append(chunk[0, :, :7].double().numpy())
        diff = np.abs(outputs[0] - outputs[1])
        changes.append(diff[:, :6].mean())
        change_mm.append(1000 * np.linalg.norm(diff[0, :3] * stats.action.std[:3]))
        valid = ~batch["action_is_pad"][0].numpy()
        errors.append(np.abs(outputs[0] - batch["action"][0].numpy())[valid, :6].mean())
    changes, change_mm = np.array(changes), np.array(change_mm)
    in_contact = np.arange(len(picks)) < min(half, len(contact))
    print(f"gate tanh(alpha) = {gate:+.4f}")
    for name, mask in (("contact (|F| > 2 N)", in_contact), ("free", ~in_contact)):
        print(f"{name:20s} frames {mask.sum():4d}: chunk change without wrench "
              f"{changes[mask].mean():.4f} (normalized), first-slot target "
              f"{change_mm[mask].mean():.3f} mm")
    print(f"prior vs demonstrated chunk: {np.mean(errors):.4f} (normalized, mean abs)")


if __name__ == "__main__":
    main()
