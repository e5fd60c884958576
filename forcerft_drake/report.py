"""The reproduction's report (``forcerft reproduce``): Table I and Table II beside the
paper's numbers (R31), Wilson 95 % intervals on every count, Fisher's exact test of ForceRFT
against the force prior and against residual imitation, outcome breakdowns, checkpoint
curves, bar charts and per-run learning curves, from the unit result files alone.

``DIR/report.md`` and ``DIR/figures/*.png``. The report names the code version, the scenario
files (with content hashes) and the seeds, so that two reports can be compared.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from forcerft_drake.outputs import content_hash, package_version, write_atomic

# R31: successes / 30 on the real robot.
PAPER_TABLE1 = {
    "smolvla_sft": {"plug_insertion": 7, "ring_on_peg": 10, "wiping": 2},
    "force_prior": {"plug_insertion": 12, "ring_on_peg": 17, "wiping": 4},
    "residual-imitation": {"plug_insertion": 19, "ring_on_peg": 22, "wiping": 8},
    "forcerft": {"plug_insertion": 25, "ring_on_peg": 27, "wiping": 11},
}
PAPER_TABLE2 = {"forcerft": 25, "no-dw": 23, "no-wrist": 19}  # plug insertion
PAPER_TRIALS = 30
LABELS = {"smolvla_sft": "SmolVLA-SFT", "force_prior": "force-conditioned prior",
          "residual-imitation": "residual imitation", "forcerft": "ForceRFT",
          "no-dw": "ForceRFT without Δw", "no-wrist": "ForceRFT without wrist feedback"}
Z95 = 1.959963984540054


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def fisher_exact(a: int, n1: int, b: int, n2: int) -> float:
    """Two-sided Fisher's exact p of a/n1 against b/n2 successes: the probability, under
    equal rates and fixed margins, of a table at most as likely as the one observed."""
    total, successes = n1 + n2, a + b

    def probability(k: int) -> float:
        return (math.comb(successes, k) * math.comb(total - successes, n1 - k)
                / math.comb(total, n1))

    observed = probability(a)
    low, high = max(0, successes - n2), min(successes, n1)
    return min(1.0, sum(p for k in range(low, high + 1)
                        if (p := probability(k)) <= observed * (1 + 1e-9)))


def outcome(result: dict) -> str:
    if result["success"]:
        return "success"
    if result["protective_stop"]:
        return f"protective stop ({result['stop_cause']})"
    if result.get("reset_needed"):
        return "reset needed"
    return "timeout"


def _trials(done: dict) -> dict[tuple[str, str, str], list[dict]]:
    """(task, method, checkpoint) -> trial results, in seed order."""
    groups: dict[tuple[str, str, str], list[dict]] = {}
    for result in done.values():
        unit = result["unit"]
        if unit["kind"] == "trial":
            groups.setdefault((unit["task"], unit["method"], unit["checkpoint"]), []).append(
                result)
    for results in groups.values():
        results.sort(key=lambda r: r["unit"]["seed"])
    return groups


def _count(results: list[dict]) -> tuple[int, int]:
    return sum(bool(r["success"]) for r in results), len(results)


def _cell(results: list[dict] | None) -> str:
    if not results:
        return "–"
    k, n = _count(results)
    lo, hi = wilson(k, n)
    return f"{k}/{n} [{100 * lo:.0f}–{100 * hi:.0f} %]"


def _code_version(root: Path) -> str:
    import subprocess

    version = package_version()
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root,
                                capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "", ""
    return f"{version} ({commit}{', modified' if dirty.strip() else ''})" if commit else version


def write_report(out: Path, config, done: dict, failed: dict[str, str] | None = None) -> Path:
    """Write ``out/report.md`` and its figures; returns the report's path."""
    from forcerft_drake.reproduce import FINAL, PRIOR_METHODS, online_variants

    out = Path(out)
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    trials = _trials(done)

    def final(task, method):  # a prior's trials, or those of an online run's final actor
        return trials.get((task, method, "" if method in PRIOR_METHODS else FINAL))

    lines = ["# ForceRFT reproduction", ""]
    lines += [f"- Code: forcerft_drake {_code_version(Path(__file__).resolve().parents[1])}",
              f"- Trials per setting: {config.trials}, seeds {config.first_seed}–"
              f"{config.first_seed + config.trials - 1}; online budget "
              f"{config.budget_minutes:g} simulated minutes per run (R29, R30)",
              "- Scenarios:"]
    for task in config.tasks:
        for name in (f"{task}.yaml", f"{task}_operator.yaml"):
            path = config.scenario_dir() / name
            if path.is_file():
                lines.append(f"  - `{path}` sha256 `{content_hash(path)[:16]}`")
    lines += ["", "Counts are successes / trials with Wilson 95 % intervals; the paper's "
              "(R31, real robot) are out of 30.", ""]

    # Table I
    methods = list(PAPER_TABLE1)
    lines += ["## Table I", "", "| method | " + " | ".join(
        f"{t} | paper" for t in config.tasks) + " |",
        "|---|" + "---|---|" * len(config.tasks)]
    for method in methods:
        cells = []
        for task in config.tasks:
            cells += [_cell(final(task, method)), f"{PAPER_TABLE1[method][task]}/30"]
        lines.append(f"| {LABELS[method]} | " + " | ".join(cells) + " |")
    lines += ["", "Fisher's exact test (two-sided) of ForceRFT against:", ""]
    lines += ["| task | force prior | residual imitation |", "|---|---|---|"]
    for task in config.tasks:
        ours = final(task, "forcerft")
        row = []
        for other in ("force_prior", "residual-imitation"):
            theirs = final(task, other)
            row.append("–" if not (ours and theirs) else
                       f"p = {fisher_exact(*_count(ours), *_count(theirs)):.3g}")
        lines.append(f"| {task} | " + " | ".join(row) + " |")

    # Fidelity: the paper's order
    lines += ["", "### Does the paper's order hold?", ""]
    for task in config.tasks:
        counts = [(_count(final(task, m))[0] if final(task, m) else None) for m in
                  reversed(methods)]
        if None in counts:
            lines.append(f"- {task}: not all methods evaluated yet.")
            continue
        held = all(a > b for a, b in zip(counts, counts[1:], strict=False))
        order = (" > " if held else ", ").join(
            f"{LABELS[m]} {c}" for m, c in zip(reversed(methods), counts, strict=True))
        lines.append(f"- {task}: {'holds' if held else 'does **not** hold'} ({order}).")

    # Table II
    if any(t == "plug_insertion" for t in config.tasks) and config.ablations:
        lines += ["", "## Table II (plug insertion)", "", "| method | ours | paper |",
                  "|---|---|---|"]
        for method, paper in PAPER_TABLE2.items():
            lines.append(f"| {LABELS[method]} | {_cell(final('plug_insertion', method))} | "
                         f"{paper}/30 |")

    # Outcomes
    lines += ["", "## Outcomes", "", "| task | method | outcomes | takeovers |",
              "|---|---|---|---|"]
    for task in config.tasks:
        for method in (*methods, *[v for v in online_variants(config, task)
                                   if v not in methods]):
            results = final(task, method)
            if not results:
                continue
            counts: dict[str, int] = {}
            for r in results:
                counts[outcome(r)] = counts.get(outcome(r), 0) + 1
            text = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
            lines.append(f"| {task} | {LABELS[method]} | {text} | "
                         f"{sum(r.get('takeovers', 0) for r in results)} |")

    # Checkpoint curves and learning curves
    lines += ["", "## Checkpoint curves", ""]
    for task in config.tasks:
        online = done.get(f"online__{task}__forcerft")
        if online is None:
            lines.append(f"- {task}: ForceRFT's run not finished yet.")
            continue
        points = _curve(trials, task, online)
        text = ", ".join(f"{cycles} cycles {k}/{n}" for cycles, k, n in points)
        lines.append(f"- {task}: {text or '–'} (`figures/curve_{task}.png`)")
        _plot_curve(figures / f"curve_{task}.png", task, points, final(task, "force_prior"))
    lines += ["", "## Online runs", "", "| task | variant | episodes | takeovers | joint "
              "cycles | simulated s | wall s |", "|---|---|---|---|---|---|---|"]
    for task in config.tasks:
        for variant in online_variants(config, task):
            result = done.get(f"online__{task}__{variant}")
            if result is None:
                continue
            c = result["counters"]
            cycles = int(result["final"].split("_")[1])
            lines.append(f"| {task} | {variant} | {c['episodes']} | {c['takeovers']} | "
                         f"{cycles} | {c['sim_seconds']:.0f} | "
                         f"{result['timing']['unit_wall_s']:.0f} |")
            _plot_learning(figures / f"learning_{task}_{variant}.png",
                           out / "online" / task / variant / "metrics.jsonl",
                           f"{task} / {variant}")
    _plot_bars(figures / "table1.png", config.tasks, methods, final)
    lines += ["", "Figures: `figures/table1.png` (Table I), `figures/curve_*.png`, "
              "`figures/learning_*.png`."]
    if failed:
        lines += ["", "## Failed units", ""] + [f"- `{k}`: {v}" for k, v in failed.items()]
    path = out / "report.md"
    write_atomic(path, "\n".join(lines) + "\n")
    return path


def _curve(trials, task: str, online: dict) -> list[tuple[int, int, int]]:
    from forcerft_drake.reproduce import FINAL

    points = []
    for name, cycles in online["checkpoints"]:
        checkpoint = FINAL if name == online["final"] else name
        results = trials.get((task, "forcerft", checkpoint))
        if results:
            points.append((cycles, *_count(results)))
    return sorted(points)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_curve(path: Path, task: str, points, prior) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.2))
    if points:
        x = [p[0] for p in points]
        rates = [p[1] / p[2] for p in points]
        errors = [wilson(p[1], p[2]) for p in points]
        ax.errorbar(x, rates, yerr=[[max(0.0, r - e[0]) for r, e in zip(rates, errors,
                                                                       strict=True)],
                                    [max(0.0, e[1] - r) for r, e in zip(rates, errors,
                                                                       strict=True)]],
                    marker="o", capsize=3, label="ForceRFT")
    if prior:
        k, n = _count(prior)
        ax.axhline(k / n, color="gray", linestyle="--", label="force prior")
    ax.set(xlabel="joint cycles", ylabel="success rate", ylim=(0, 1), title=task)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_bars(path: Path, tasks, methods, final) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 3.2))
    width = 0.8 / len(methods)
    for i, method in enumerate(methods):
        rates, errors = [], [[], []]
        for task in tasks:
            results = final(task, method)
            k, n = _count(results) if results else (0, 0)
            rate = k / n if n else 0.0
            lo, hi = wilson(k, n) if n else (0.0, 0.0)
            rates.append(rate)
            errors[0].append(max(0.0, rate - lo))  # rounding at 0 % and 100 %
            errors[1].append(max(0.0, hi - rate))
        ax.bar([t + i * width for t in range(len(tasks))], rates, width, yerr=errors,
               capsize=2, label=LABELS[method])
    ax.set_xticks([t + 0.4 - width / 2 for t in range(len(tasks))], tasks)
    ax.set(ylabel="success rate", ylim=(0, 1), title="Table I")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_learning(path: Path, metrics: Path, title: str) -> None:
    if not metrics.is_file():
        return
    rows = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
    if not rows:
        return
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.2))
    t = [r["sim_seconds"] / 60 for r in rows]
    ax.plot(t, [r["takeovers"] for r in rows], label="takeovers (total)")
    ax.plot(t, [sum(x["success"] for x in rows[:i + 1]) for i in range(len(rows))],
            label="successes (total)")
    ax2 = ax.twinx()
    ax2.plot(t, [r["cycles"] for r in rows], color="gray", linestyle=":",
             label="joint cycles")
    ax.set(xlabel="simulated minutes", title=title)
    ax2.set_ylabel("joint cycles")
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
