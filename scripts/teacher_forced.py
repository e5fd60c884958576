"""A prior on its own demonstration frames (teacher-forced, no closed loop): how far its
predicted targets lie from the labels (issue 10's diagnosis, docs/prior.md "Session 18").

    .venv/bin/python scripts/teacher_forced.py PRIOR_DIR DEMOS_DIR [--episodes 25] \
        [--yaw-seconds 3 --yaw-every 30]

- lateral: frames in the last 4 s to 1 s of each episode; the chunk's last slot, predicted
  minus labelled, in mm (mean, median, std per axis);
- yaw: every ``--yaw-every``-th frame of each episode's first ``--yaw-seconds`` (default:
  frames 0, 30 and 60); the yaw change over the chunk in the labels and in the prediction,
  in degrees, and their correlation. An expert that turns over the socket (session 19)
  turns 1-3 s in: ``--yaw-seconds 5 --yaw-every 10`` covers it.
- ``--pressed-turns N``: instead, up to N chunk starts (imitable frames) that press on the
  fixture (f_z > 2 N) and whose label turns more than 3 deg by the chunk's end: the
  recovery turns in contact of ``expert.recover_height`` < 0 (docs/prior.md, "Session 26").
  Prints the labelled and predicted turn by slots 24 and 49.
- ``--whole N``: instead, every N-th frame of each episode from its start to its end: the
  distance of the chunk's slots 9 and 49 from the labels', laterally and vertically, in mm,
  beside the labels' distance from the state (the error of a plan to hold still), over all
  frames and over those before the episode's first press (f_z > 2 N). ``--samples K``
  adds, on frames where the expert moves >= 20 mm across by slot 49, how often the chunk's
  move points within 45 deg of the expert's, for the deterministic chunk and K chunks drawn
  with SmolVLA's noise: a learnt two-way choice (which way a pass goes) shows in the draws
  even where the deterministic chunk averages it away.
  Run on the training demonstrations and on held-out ones (``collect-demos --first-seed
  1000``), it tells fitting from generalizing (docs/prior.md, "Session 29": wiping).
- ``--pressing N``: instead, up to N chunk starts (evenly spaced) where the expert presses
  (f_z > 2 N) and its label stays down through slot 9 (no lift within 1 s): the label's and
  the chunk's height at slot 9 relative to the state, for the deterministic chunk and
  ``--samples K`` drawn ones, and how often each plans to rise by more than 5 mm: a prior
  that alternates between pressing and lifting in closed loop (docs/prior.md, "Session
  33": wiping) draws lifts here.
- ``--finishing N``: instead, the first N episodes' finish: the chunk starts 0.5 s and 0.2 s
  before each episode's last frame in contact (f_z > 2 N), where the expert is about to
  make its final lift (wiping: off the clean board). The label's and the chunk's height at
  slot 49 relative to the state, deterministic and ``--samples K`` drawn, and how often
  each rises by more than 20 mm (docs/prior.md, "Session 35": ``--final-weight``).
The decoder starts from x_1 = 0 (noise_scale 0), so the figures do not depend on a seed.
"""

import argparse

import numpy as np
import torch

from forcerft_drake.actions import from_model, wrap_angle
from forcerft_drake.prior.demo_data import FINISH_CONTACT_FORCE, IMAGE_KEYS, DemoChunks, open_demos
from forcerft_drake.prior.runtime import PriorPolicy


def observation(chunks: DemoChunks, i: int) -> dict:
    return {"tcp_state": chunks.states[i], "wrench": chunks.wrenches[i],
            "instruction": chunks.instruction,
            "images": {camera: chunks.images[key][i].numpy().transpose(1, 2, 0)
                       for camera, key in zip(("camera_ext", "camera_wrist"), IMAGE_KEYS,
                                              strict=True)}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("prior")
    parser.add_argument("demos")
    parser.add_argument("--episodes", type=int, default=25)
    parser.add_argument("--yaw-seconds", type=float, default=3.0)
    parser.add_argument("--yaw-every", type=int, default=30, help="frames (30 a second)")
    parser.add_argument("--pressed-turns", type=int, default=0, metavar="N")
    parser.add_argument("--whole", type=int, default=0, metavar="N")
    parser.add_argument("--pressing", type=int, default=0, metavar="N")
    parser.add_argument("--finishing", type=int, default=0, metavar="N")
    parser.add_argument("--samples", type=int, default=0, metavar="K",
                        help="with --whole: also K chunks drawn with SmolVLA's noise (torch "
                        "seed 0): how often their move points the expert's way")
    args = parser.parse_args()
    torch.set_num_threads(1)
    prior = PriorPolicy(args.prior, noise_scale=0.0)
    chunks = DemoChunks(open_demos(args.demos))
    if args.pressed_turns:
        pressed_turns(prior, chunks, args.pressed_turns)
        return
    if args.whole:
        whole_episodes(prior, chunks, args.episodes, args.whole, args.samples)
        return
    if args.pressing:
        pressing(prior, chunks, args.pressing, args.samples)
        return
    if args.finishing:
        finishing(prior, chunks, args.finishing, args.samples)
        return
    lateral, yaw = [], []
    for episode in np.unique(chunks.episode)[:args.episodes]:
        rows = np.flatnonzero(chunks.episode == episode)
        frames = [(i, "lateral") for i in rows[max(0, len(rows) - 120):len(rows) - 30:10]]
        frames += [(i, "yaw") for i in rows[0:round(30 * args.yaw_seconds):args.yaw_every]]
        for i, kind in frames:
            predicted = from_model(prior(observation(chunks, i)), chunks.states[i],
                                   prior.stats.action)
            label, _ = chunks.chunk(i)
            if kind == "lateral":
                lateral.append(1000 * (predicted[-1, :2] - label[-1, :2]))
            else:
                s = chunks.states[i, 5]
                yaw.append(np.degrees([wrap_angle(label[-1, 5] - s),
                                       wrap_angle(predicted[-1, 5] - s)]))
    lateral, yaw = np.array(lateral), np.array(yaw)
    print(f"lateral, last slot, predicted - label (mm) over {len(lateral)} frames: mean "
          f"{lateral.mean(0).round(2)}, median {np.median(lateral, 0).round(2)}, std "
          f"{lateral.std(0).round(2)}")
    print(f"yaw change over the chunk (deg) over {len(yaw)} frames: labels mean |.| "
          f"{np.abs(yaw[:, 0]).mean():.2f}, predicted mean |.| {np.abs(yaw[:, 1]).mean():.2f}, "
          f"correlation {np.corrcoef(yaw[:, 0], yaw[:, 1])[0, 1]:.2f}")
    # A prior may turn one way and not the other (docs/prior.md, "Session 22").
    for name, rows in (("positive", yaw[:, 0] > 1.0), ("negative", yaw[:, 0] < -1.0)):
        if rows.any():
            fit = np.polyfit(yaw[rows, 0], yaw[rows, 1], 1)[0] if rows.sum() > 1 else np.nan
            print(f"  labelled turns {name} (> 1 deg): {rows.sum()} frames, labels mean "
                  f"{yaw[rows, 0].mean():.2f}, predicted mean {yaw[rows, 1].mean():.2f}, "
                  f"slope {fit:.2f}")
    for label, predicted in yaw[np.argsort(-np.abs(yaw[:, 0]))[:5]]:
        print(f"  label {label:6.1f}  predicted {predicted:6.1f}")


def whole_episodes(prior, chunks: DemoChunks, episodes: int, every: int,
                   samples: int = 0) -> None:
    errors = []  # per frame: lateral and vertical at slot 9, then at slot 49 (mm)
    directions = []  # per frame: whether each chunk (deterministic, K draws) goes the expert's way
    sampler = PriorPolicy(prior.checkpoint, noise_scale=1.0) if samples else None
    if sampler is not None:
        sampler.reset(0)
    approach = []  # whether the frame comes before the episode's first press (f_z > 2 N)
    for episode in np.unique(chunks.episode)[:episodes]:
        rows = np.flatnonzero(chunks.episode == episode)
        pressed = np.flatnonzero(chunks.wrenches[rows, 2] > 2.0)
        first_press = rows[pressed[0]] if len(pressed) else rows[-1] + 1
        for i in rows[::every]:
            approach.append(i < first_press)
            obs = observation(chunks, i)
            predicted = from_model(prior(obs), chunks.states[i], prior.stats.action)
            label, _ = chunks.chunk(i)
            row = []
            # Beside each error, the label's own move from the state: the error of a prior
            # that plans to hold still. A prior whose error is no smaller has learnt nothing
            # of where the expert goes.
            for plan in (predicted, chunks.states[i][None, :].repeat(len(label), 0)):
                d = 1000 * (plan[:, :3] - label[:, :3])
                row += [np.linalg.norm(d[9, :2]), abs(d[9, 2]),
                        np.linalg.norm(d[49, :2]), abs(d[49, 2])]
            errors.append(row)
            if sampler is not None:
                # A prior that has learnt a many-way choice (which stroke, which way a
                # pass goes) can miss with its one deterministic chunk and still hold the
                # expert's way among its draws; one that has not learnt it misses with all.
                move = label[49, :2] - chunks.states[i, :2]
                if np.linalg.norm(move) >= 0.02:
                    plans = [predicted] + [from_model(sampler(obs), chunks.states[i],
                                                      sampler.stats.action)
                                           for _ in range(samples)]
                    directions.append([_within_45(plan[49, :2] - chunks.states[i, :2], move)
                                       for plan in plans])
    approach = np.array(approach)
    # Before the first press the expert's way is unambiguous (to the fixture, or the ink);
    # later a Markov prior may not tell, e.g., which way a wiping pass goes next.
    for name, e in (("all", np.array(errors)), ("before the first press",
                                                np.array(errors)[approach])):
        if not len(e):
            continue
        print(f"{name}: {len(e)} frames of {min(episodes, len(np.unique(chunks.episode)))} "
              "episodes, predicted - label (mm), median [p90]; holding still - label beside:")
        for k, row in enumerate(("slot 9 lateral", "slot 9 vertical", "slot 49 lateral",
                                 "slot 49 vertical")):
            print(f"  {row:17s} {np.median(e[:, k]):7.1f} [{np.percentile(e[:, k], 90):7.1f}]"
                  f"   hold {np.median(e[:, k + 4]):7.1f} "
                  f"[{np.percentile(e[:, k + 4], 90):7.1f}]")
    if directions:
        b = np.array(directions, dtype=float)
        print(f"frames where the expert moves >= 20 mm across by slot 49: {len(b)}; the "
              f"chunk's move by slot 49 within 45 deg of the expert's: deterministic "
              f"{b[:, 0].mean():.0%}, {samples} drawn chunks {b[:, 1:].mean():.0%}, frames "
              f"with at least one draw so {b[:, 1:].any(1).mean():.0%} (directions at "
              "random: 25 %, and 1 - 0.75^K of the frames)")


def _within_45(move: np.ndarray, reference: np.ndarray) -> bool:
    norm = np.linalg.norm(move) * np.linalg.norm(reference)
    return bool(norm > 0 and move @ reference / norm >= np.cos(np.pi / 4))


def finishing(prior, chunks: DemoChunks, episodes: int, samples: int) -> None:
    picked = []
    for episode in np.unique(chunks.episode)[:episodes]:
        rows = np.flatnonzero(chunks.episode == episode)
        pressed = rows[chunks.wrenches[rows, 2] > FINISH_CONTACT_FORCE]  # as --final-weight
        if len(pressed):
            picked += [i for i in (pressed[-1] - 15, pressed[-1] - 6) if chunks.imitable[i]]
    _print_rises(_rises(prior, chunks, picked, samples, 49), samples, 49, 20.0,
                 f"{len(picked)} chunk starts 0.5 s and 0.2 s before the last frame in contact "
                 f"of {min(episodes, len(np.unique(chunks.episode)))} episodes.")


def pressing(prior, chunks: DemoChunks, limit: int, samples: int) -> None:
    starts = [i for i in chunks.starts if chunks.wrenches[i, 2] > 2.0
              and chunks.chunk(i)[0][:10, 2].max() - chunks.states[i, 2] < 0.002]
    picked = np.asarray(starts)[np.linspace(0, len(starts) - 1, min(limit, len(starts)))
                                .round().astype(int)]
    _print_rises(_rises(prior, chunks, picked, samples, 9), samples, 9, 5.0,
                 f"{len(starts)} imitable chunk starts press (f_z > 2 N) and stay down "
                 f"through slot 9; {len(picked)} of them, evenly spaced.")


def _rises(prior, chunks: DemoChunks, picked, samples: int, slot: int) -> np.ndarray:
    """Per frame: the label's, the deterministic chunk's and K drawn chunks' height at
    ``slot`` relative to the state, in mm."""
    sampler = PriorPolicy(prior.checkpoint, noise_scale=1.0) if samples else None
    if sampler is not None:
        sampler.reset(0)
    rises = []
    for i in picked:
        obs, z = observation(chunks, i), chunks.states[i, 2]
        plans = [chunks.chunk(i)[0], from_model(prior(obs), chunks.states[i],
                                                prior.stats.action)]
        plans += [from_model(sampler(obs), chunks.states[i], sampler.stats.action)
                  for _ in range(samples)]
        rises.append([1000 * (plan[slot, 2] - z) for plan in plans])
    return np.array(rises)


def _print_rises(r: np.ndarray, samples: int, slot: int, rise_mm: float, what: str) -> None:
    print(f"{what} Slot {slot} height - state (mm), median [p10, p90], and the share that "
          f"rises > {rise_mm:g} mm:")
    for name, column in (("label", r[:, :1]), ("deterministic", r[:, 1:2]),
                         (f"{samples} draws", r[:, 2:])):
        if column.size:
            print(f"  {name:14s} {np.median(column):7.1f} [{np.percentile(column, 10):6.1f}, "
                  f"{np.percentile(column, 90):6.1f}]  rises {np.mean(column > rise_mm):.0%}")


def pressed_turns(prior, chunks: DemoChunks, limit: int) -> None:
    turns = []
    for i in chunks.starts:
        if chunks.wrenches[i, 2] <= 2.0:
            continue
        label, _ = chunks.chunk(i)
        if abs(np.degrees(wrap_angle(label[-1, 5] - chunks.states[i, 5]))) > 3.0:
            turns.append(i)
    picked = np.asarray(turns)[np.linspace(0, len(turns) - 1, min(limit, len(turns)))
                               .round().astype(int)]
    rows = []
    for i in picked:
        predicted = from_model(prior(observation(chunks, i)), chunks.states[i],
                               prior.stats.action)
        label, _ = chunks.chunk(i)
        s = chunks.states[i, 5]
        rows.append([np.degrees(wrap_angle(a[slot, 5] - s))
                     for a in (label, predicted) for slot in (24, 49)])
    rows = np.array(rows)
    print(f"{len(turns)} imitable chunk starts press (f_z > 2 N) and turn > 3 deg; "
          f"{len(rows)} of them, evenly spaced:")
    print("  label@24 label@49 | predicted@24 predicted@49 (deg)")
    for r in rows:
        print(f"  {r[0]:8.1f} {r[1]:8.1f} | {r[2]:12.1f} {r[3]:12.1f}")
    fit = np.polyfit(rows[:, 1], rows[:, 3], 1)[0] if len(rows) > 1 else np.nan
    print(f"mean |label@49| {np.abs(rows[:, 1]).mean():.1f}, mean |predicted@49| "
          f"{np.abs(rows[:, 3]).mean():.1f}, slope {fit:.2f}, correlation "
          f"{np.corrcoef(rows[:, 1], rows[:, 3])[0, 1]:.2f}")


if __name__ == "__main__":
    main()
