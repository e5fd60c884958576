"""The reproduction's report (``forcerft reproduce``): Table I and Table II beside the
paper's numbers (R31), Wilson 95 % intervals on every count, Fisher's exact test of ForceRFT
against the force prior and against residual imitation, outcome breakdowns, checkpoint
curves, bar charts and per-run learning curves, from the unit result files alone; and, for
every adjacent pair of Table I where the paper's order does not hold or is not separated, a
paragraph of why, from the result files and the trials' MCAP records where there are any.

``DIR/report.md`` and ``DIR/figures/*.png``. The report names the code version, the scenario
files (with content hashes) and the seeds, so that two reports can be compared.
"""

from __future__ import annotations

import json
import math
import statistics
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
SEPARATED_P = 0.05  # an adjacent pair of Table I is "separated" below this Fisher p
OFFSET_KEYS = {"plug_offset_xy": "plug_bottom_height", "ring_offset_xy": "ring_bottom_height"}
RESTING = {"plug_insertion": "on the socket's rim", "ring_on_peg": "on the peg's top"}
ENTRY_TOLERANCE = 1e-3  # m: a failure this close to the entry height never went in
AT_BOUND = 0.95  # a residual axis at this fraction of c_res counts as at the bound


def _shown_path(path: Path) -> str:
    """A scenario's path as the report names it: relative to the checkout when it lies in
    it, so that reports made in two clones name their scenarios alike (the hash tells
    whether the files are the same)."""
    from forcerft_drake.scenario import DIAGRAMS

    root = DIAGRAMS.parent
    try:
        return str(Path(path).resolve().relative_to(root))
    except ValueError:
        return str(path)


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


def code_version() -> str:
    """This checkout's package version and git commit."""
    return _code_version(Path(__file__).resolve().parents[1])


def _median(values):
    return statistics.median(values) if values else None


def _mm(value: float) -> str:
    return f"{1000 * value:.1f}"


def _pct(value: float) -> str:
    return f"{100 * value:.0f}"


def _p(value: float) -> str:
    return f"{value:.3g}"


def _outcome_text(results: list[dict], task: str) -> str:
    """"26 timeouts (25 resting on the socket's rim), 1 protective stop (force)"."""
    counts: dict[str, int] = {}
    for r in results:
        if not r["success"]:
            counts[outcome(r)] = counts.get(outcome(r), 0) + 1
    if not counts:
        return "no failures"
    parts = []
    for name, count in sorted(counts.items(), key=lambda item: (-item[1], item[0])):
        plural = (name.replace("timeout", "timeouts").replace("reset", "resets")
                  .replace("stop", "stops") if count != 1 else name)
        text = f"{count} {plural}"
        if name == "timeout" and task in RESTING:
            resting = sum(_at_entry(r) is True for r in results
                          if not r["success"] and outcome(r) == "timeout")
            if resting:
                text += f" ({resting} resting {RESTING[task]})"
        parts.append(text)
    return ", ".join(parts)


def _offset_height(result: dict) -> tuple[float | None, float | None]:
    """The held object's final lateral offset from the fixture's axis and its height above
    full insertion (m), where the task reports them."""
    state = result.get("final_task_state") or {}
    for key, height in OFFSET_KEYS.items():
        if key in state:
            return math.hypot(*state[key]), state.get(height)
    return None, None


def _entry_height(result: dict) -> float | None:
    params = (result.get("initial_state") or {}).get("params") or {}
    if "entry_z" not in params:
        return None
    return params["entry_z"] - params.get("goal_depth_z", 0.0)


def _at_entry(result: dict) -> bool | None:
    """Whether a failed trial ended with the object not inserted at all: at or above the
    fixture's entry height (None where the result does not say)."""
    _, height = _offset_height(result)
    entry = _entry_height(result)
    if height is None or entry is None:
        return None
    return height >= entry - ENTRY_TOLERANCE


def _record_facts(out: Path, results: list[dict], bound: dict | None) -> dict:
    """From the trials' record digests (their own, or their MCAP records read now): how much
    of R16's bound the residual used, the lateral shift it gave the command, and the
    failures' contact force over their last second."""
    from forcerft_drake.records import RecordError, read_episode, record_digest

    facts = {"records": 0, "use": [], "lateral_mm": [], "at_bound": 0, "decisions": 0,
             "force": []}
    for result in results:
        digest = result.get("record_digest")
        if digest is None or (bound is not None and "use" not in digest):
            if not result.get("record"):
                continue
            try:
                digest = record_digest(read_episode(out / result["record"]), bound)
            except (RecordError, OSError):
                continue
        facts["records"] += 1
        if bound is not None:
            facts["use"] += digest["use"]
            facts["lateral_mm"] += digest["lateral_mm"]
            facts["at_bound"] += sum(u >= AT_BOUND for u in digest["use"])
            facts["decisions"] += digest["decisions"]
        if not result["success"] and digest["last_second_force"] is not None:
            facts["force"].append(digest["last_second_force"])
    return facts


def why_paragraphs(out: Path, config, done: dict, final, bound_of) -> list[str]:
    """One paragraph per task and adjacent pair of the paper's order (ForceRFT > residual
    imitation > force prior > SmolVLA-SFT) that is reversed, tied, or not separated
    (Fisher p >= SEPARATED_P), built from the numbers of the result files and records.
    ``bound_of(task)``: R16's bound (``reproduce.residual_bound_summary``) or None."""
    order = list(reversed(PAPER_TABLE1))  # ForceRFT first
    lines = []
    for task in config.tasks:
        task_lines = []
        for high, low in zip(order, order[1:], strict=False):
            a, b = final(task, high), final(task, low)
            if not (a and b):
                continue
            (ka, na), (kb, nb) = _count(a), _count(b)
            p = fisher_exact(ka, na, kb, nb)
            if ka > kb and p < SEPARATED_P:
                continue
            task_lines.append(_why(out, done, task, (high, a), (low, b), p,
                                   bound_of(task)))
        if task_lines:
            lines += task_lines
        elif all(final(task, m) for m in order):
            lines.append(f"- **{task}**: every adjacent pair is in the paper's order and "
                         f"separated (Fisher p < {SEPARATED_P:g}).")
    return lines


def _why(out, done, task, high, low, p, bound) -> str:
    from forcerft_drake.reproduce import PRIOR_METHODS

    (ma, a), (mb, b) = high, low
    la, lb = LABELS[ma], LABELS[mb]
    (ka, na), (kb, nb) = _count(a), _count(b)
    (loa, hia), (lob, hib) = wilson(ka, na), wilson(kb, nb)
    verdict = ("reversed" if ka < kb else "tied, not separated" if ka == kb else
               "in the paper's order but not separated")
    overlap = "overlap" if loa <= hib and lob <= hia else "do not overlap"
    text = [f"- **{task}, {la} vs {lb}:** {ka}/{na} vs {kb}/{nb}, {verdict} (Fisher p = "
            f"{_p(p)}; Wilson 95 % intervals {_pct(loa)}–{_pct(hia)} % and "
            f"{_pct(lob)}–{_pct(hib)} % {overlap})."]
    text.append(f"Failures: {la} {_outcome_text(a, task)}; {lb} {_outcome_text(b, task)}.")

    lateral = {}
    for method, results in ((ma, a), (mb, b)):
        failures = [_offset_height(r) for r in results if not r["success"]]
        lateral[method] = _median([o for o, _ in failures if o is not None])
        heights = [h for _, h in failures if h is not None]
        lateral[method, "height"] = _median(heights)
    if lateral[ma] is not None and lateral[mb] is not None:
        sentence = (f"The failures end a median {_mm(lateral[ma])} and {_mm(lateral[mb])} mm "
                    "off the fixture's axis")
        if lateral[ma, "height"] is not None and lateral[mb, "height"] is not None:
            sentence += (f", {_mm(lateral[ma, 'height'])} and {_mm(lateral[mb, 'height'])} "
                         "mm above full insertion")
        if bound is not None:
            reach = max(bound["translation_mm"][:2]) / 1000
            beyond = min(lateral[ma], lateral[mb]) > reach * math.sqrt(2)
            source = (" (from the scenario's prior as it is now: these trials predate "
                      "recording it)" if bound.get("source") == "scenario" else "")
            sentence += (f"; the residual's bound (R16) is {_mm(reach)} mm per lateral axis"
                         f"{source}"
                         f"{', so those offsets are beyond its reach' if beyond else ''}")
        text.append(sentence + ".")
    inked = {}
    for method, results in ((ma, a), (mb, b)):
        states = [r.get("final_task_state") or {} for r in results if not r["success"]]
        inked[method] = _median([st["cells_remaining"] / st["cells_total"] for st in states
                                 if st.get("cells_total")])
    if inked[ma] is not None and inked[mb] is not None:
        text.append(f"The failures leave a median {_pct(inked[ma])} and {_pct(inked[mb])} % "
                    "of the board's cells inked.")

    times = {m: _median([r["duration"] for r in rs if r["success"]]) for m, rs in
             ((ma, a), (mb, b))}
    if any(t is not None for t in times.values()):
        shown = [f"{LABELS[m]} {t:.1f} s" if t is not None else f"{LABELS[m]} –"
                 for m, t in times.items()]
        text.append(f"Median time to success: {', '.join(shown)}.")

    by_seed = ({r["unit"]["seed"]: r["success"] for r in a},
               {r["unit"]["seed"]: r["success"] for r in b})
    common = sorted(set(by_seed[0]) & set(by_seed[1]))
    if common:
        same = sum(by_seed[0][s] == by_seed[1][s] for s in common)
        states = ({r["unit"]["seed"]: r.get("final_task_state") for r in a},
                  {r["unit"]["seed"]: r.get("final_task_state") for r in b})
        identical = sum(bool(states[0][s]) and states[0][s] == states[1][s] for s in common)
        sentence = f"Per seed they agree on {same} of {len(common)} trials"
        if identical:
            # Bit-equal final states mean the two controllers drove the same episode.
            sentence += f", with identical final task states on {identical}"
        text.append(sentence + ".")

    takeovers = [sum(r.get("takeovers", 0) for r in rs) for rs in (a, b)]
    if any(takeovers):
        text.append(f"Takeovers in these autonomous trials: {takeovers[0]} and "
                    f"{takeovers[1]}.")

    forces = {}
    for method, results in ((ma, a), (mb, b)):
        facts = _record_facts(out, results, bound)
        forces[method] = _median(facts["force"])
        online = done.get(f"online__{task}__{method}")
        if online is not None:
            c = online["counters"]
            cycles = int(online["final"].split("_")[1])
            run = (f"{LABELS[method]}'s online run: {c['episodes']} episodes, "
                   f"{c['takeovers']} takeovers and {cycles} joint cycles in "
                   f"{c['sim_seconds'] / 60:.1f} simulated minutes")
            if "imitation_updates" in c:
                run += f" ({c['imitation_updates']} imitation updates)"
            text.append(run + ".")
        if online is not None or method not in PRIOR_METHODS:
            if facts["decisions"]:
                text.append(
                    f"{LABELS[method]}'s residual used a median "
                    f"{_pct(statistics.median(facts['use']))} % of its bound (a lateral "
                    f"shift of {statistics.median(facts['lateral_mm']):.2f} mm) over "
                    f"{facts['decisions']} autonomous decisions in {facts['records']} "
                    f"trial records, at the bound in "
                    f"{_pct(facts['at_bound'] / facts['decisions'])} % of them.")
            elif not facts["records"]:
                text.append(f"{LABELS[method]}'s trials have no records, so how far its "
                            "residual moved the command is not known here.")
    if forces[ma] is not None and forces[mb] is not None:
        text.append(f"Median contact force over the failures' last second: "
                    f"{forces[ma]:.1f} and {forces[mb]:.1f} N.")
    return " ".join(t[0].upper() + t[1:] for t in text)


def write_report(out: Path, config, done: dict, failed: dict[str, str] | None = None,
                 units_code: list[str] | None = None) -> Path:
    """Write ``out/report.md`` and its figures; returns the report's path."""
    from forcerft_drake.reproduce import FINAL, PRIOR_METHODS, online_variants

    out = Path(out)
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    trials = _trials(done)

    def final(task, method):  # a prior's trials, or those of an online run's final actor
        return trials.get((task, method, "" if method in PRIOR_METHODS else FINAL))

    lines = ["# ForceRFT reproduction", ""]
    here = code_version()
    if units_code and units_code != [here]:
        # Re-rendered (--report-only) or resumed by other code: both are named.
        lines += [f"- Code: units run by forcerft_drake {', then '.join(units_code)}; this "
                  f"report rendered by {here}"]
    else:
        lines += [f"- Code: forcerft_drake {here}"]
    lines += [
              f"- Trials per setting: {config.trials}, seeds {config.first_seed}–"
              f"{config.first_seed + config.trials - 1}; online budget "
              f"{config.budget_minutes:g} simulated minutes per run (R29, R30)",
              "- Scenarios:"]
    for task in config.tasks:
        for name in (f"{task}.yaml", f"{task}_operator.yaml"):
            path = config.scenario_dir() / name
            if path.is_file():
                lines.append(f"  - `{_shown_path(path)}` sha256 `{content_hash(path)[:16]}`")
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
    why = why_paragraphs(out, config, done, final, lambda task: _bound(
        config, task, [r for m in methods for r in (final(task, m) or [])]))
    if why:
        lines += ["", "### Where the order does not hold, and why", "",
                  "Each adjacent pair of the paper's order that is reversed, tied or not "
                  f"separated (Fisher p ≥ {SEPARATED_P:g}), from the result files and, where "
                  "the trials have them, their MCAP records (`records/`, or the digest of each "
                  "in its result file; \"trial records\" counts either).", ""]
        lines += why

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


def _bound(config, task: str, results: list[dict]) -> dict | None:
    """R16's bound as the trials ran it, or (results written before trials carried it) as
    the task's scenario gives it now."""
    from forcerft_drake.reproduce import scenario_residual_bound

    for result in results:
        if result.get("residual_bound"):
            return result["residual_bound"]
    bound = scenario_residual_bound(config, task)
    return None if bound is None else {**bound, "source": "scenario"}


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
