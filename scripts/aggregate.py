"""Tables and curves from many runs: a sweep folder, a benchmark's output folder, or any run folders.

    python scripts/aggregate.py sweeps/<sweep name> --output results/ablation
    python scripts/aggregate.py runs/ --output summary

Every folder under the given paths that holds ``config.json`` and ``eval.csv`` of a finished run is a run: one
with ``final_model.pt``, or whose ``eval.csv`` reaches the config's ``total_timesteps`` (a run's files copied
without its model, as under ``docs/``); unfinished ones are counted and left out. ``--metric`` picks the number:
``mean_return`` from ``eval.csv`` (greedy evaluation episodes), an episode extra from
``eval_extras.csv`` (``success`` on MiniGrid, ``crafter_score``, ``unique_positions``), or
``train_return``: at each evaluation step, the mean return of the last ``--window`` training episodes
that ended before it (exploration on), read from the run's TensorBoard log: the protocol of curves
such as MinAtar's and Dopamine's, which have no separate evaluation. Runs whose
settings differ only in ``--seed`` (and in where they were written and what their checkpoints
hold) form one group; a group is named
by its training file and by the settings that differ between groups (a setting missing from some
runs' configs, written before that flag existed, does not count), or by its ``--variant`` name
when the runs are trials of a sweep with variants. For each (group, env) the
final greedy evaluations of the runs give: their mean +- std, their interquartile mean (IQM: the
mean of the middle 50 %, Agarwal et al. 2021) and a 95 % percentile-bootstrap confidence interval of
the IQM (``--resamples`` resamples of the runs). Writes ``<output>.csv`` and ``<output>.md``, and
``<output>_<env>.png``: each group's evaluation curve, the mean over runs with a 95 % bootstrap band.
``<output>_runs.csv`` has each run's own final number (group, env, seed, step, value, folder).
``<output>_by_env.md`` is the same result as one row per env and one column per group (mean +- std;
``-`` where a group has no runs on that env), the shape of the README's tables; ``--columns``
orders its columns.

The IQM and its interval are computed here in numpy rather than with ``rliable``: for one task
and a handful of runs, rliable's stratified bootstrap is this same resampling, and the tables then
need no further package. With 3 runs the IQM equals the mean (nothing is trimmed).

**Across envs** (``--normalize scores.json``, needs ``pip install -e ".[rliable]"``): the file gives,
per env id, the ``random`` and ``human`` scores and the published score of each reference agent
(``benchmarks/atari100k_scores.json`` is Atari 100k's): one number (a published mean: one run per
env) or a list of per-run scores (the same number of runs on every env). Each run's final number becomes a
human-normalized score, (score - random) / (human - random). For each group with runs on every env
of the file that has runs, over the seeds it ran on all of them: the IQM and the optimality gap over
(runs x envs) with 95 % stratified-bootstrap CIs, and a performance profile, all computed by
``rliable`` (Agarwal et al. 2021). Writes
``<output>_normalized.md`` (per env and group: the per-seed scores, mean +- std, the normalized mean,
the references), ``<output>_across_envs.md`` and ``.json``, and ``<output>_profile.png``.
"""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

from dqn_core.errors import UsageError
from dqn_core.run import install_one_line_errors, read_scalars

# what a run is called, where it ran, and what its checkpoints hold: none of these changes what it learns
# (tests/test_resume.py checks the checkpoint flags)
IGNORED = {"seed", "run_name", "output_dir", "resume", "device", "exp_name", "env_id", "checkpoint_freq", "save_buffer"}


@dataclass
class Args:
    paths: tyro.conf.Positional[list[str]]
    """sweep folders, benchmark output folders or run folders"""
    output: str = "aggregate"
    """prefix of the files to write: <output>.csv, <output>.md, <output>_<env>.png"""
    resamples: int = 2000
    """bootstrap resamples for the confidence intervals, >= 100"""
    metric: str = "mean_return"
    """what to aggregate: mean_return (eval.csv), train_return (training episodes, from tb/), or a column of
    eval_extras.csv such as success or crafter_score"""
    window: int = 100
    """training episodes averaged per point for --metric train_return, >= 1"""
    columns: list[str] | None = None
    """groups in the order of the by-env table's columns (None: every group, sorted); others are left out of it"""
    at_step: int | None = None
    """score every run at its evaluation at this step, >= 1 (a run counts once its eval.csv reaches it, finished
    or not; later evaluations are left out); None: finished runs, each at its last evaluation"""
    normalize: str | None = None
    """JSON of per-env random, human and reference-agent scores: adds human-normalized scores and the IQM,
    optimality gap and performance profile across envs (rliable)"""


def training_returns(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """(steps, returns) of every training episode a run logged to TensorBoard, in step order."""
    points = read_scalars(folder / "tb").get("charts/episodic_return", [])
    return np.array([p[0] for p in points], dtype=np.int64), np.array([p[1] for p in points], dtype=float)


def shared_points(members: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values): the steps every run of a group has a point at (a run evaluated more often has points
    between them, left out) and each run's value there, one row per run."""
    steps = members[0]["steps"]
    for m in members[1:]:
        steps = np.intersect1d(steps, m["steps"])
    return steps, np.array([m["returns"][np.searchsorted(m["steps"], steps)] for m in members])


def windowed(steps: np.ndarray, returns: np.ndarray, at: np.ndarray, window: int) -> np.ndarray:
    """At each step of ``at``: the mean of the last ``window`` returns of episodes that ended before it (nan: none)."""
    ends = np.searchsorted(steps, at, side="left")
    return np.array([returns[max(0, end - window):end].mean() if end else np.nan for end in ends])


def finished(folder: Path, config: dict, at_step: int | None = None) -> bool:
    """Whether the run counts: it reached ``at_step`` if given, else its ``total_timesteps`` (or saved its model)."""
    if at_step is None and (folder / "final_model.pt").is_file():
        return True
    with (folder / "eval.csv").open() as f:
        steps = [int(r["step"]) for r in csv.DictReader(f) if r.get("step")]
    goal = at_step if at_step is not None else int(config.get("total_timesteps", -1))
    return bool(steps) and goal >= 0 and max(steps) >= goal


def find_runs(paths: list[str], metric: str = "mean_return", window: int = 100,
              at_step: int | None = None) -> list[dict]:
    runs, unfinished = [], 0
    table = "eval_extras.csv" if metric not in ("mean_return", "train_return") else "eval.csv"
    column = "mean_return" if metric == "train_return" else metric
    for path in paths:
        for config in sorted(Path(path).expanduser().rglob("config.json")):
            eval_csv = config.parent / table
            if not (config.parent / "eval.csv").is_file():
                continue
            settings = json.loads(config.read_text())
            if not finished(config.parent, settings, at_step):
                unfinished += 1
                continue
            rows = []
            if eval_csv.is_file():
                with eval_csv.open() as f:
                    rows = [r for r in csv.DictReader(f)
                            if r.get(column) and (at_step is None or int(r["step"]) <= at_step)]
            if rows:
                steps = np.array([int(r["step"]) for r in rows])
                values = np.array([float(r[column]) for r in rows])
                if metric == "train_return":
                    values = windowed(*training_returns(config.parent), steps, window)
                runs.append({"folder": config.parent, "config": settings,
                             "steps": steps, "returns": values})
    if unfinished:
        goal = f"step {at_step}" if at_step is not None else "total_timesteps"
        print(f"left out {unfinished} unfinished run(s) (no evaluation at {goal}"
              f"{'' if at_step is not None else ', no final_model.pt'})")
    if not runs:
        raise UsageError(f"no finished run folders with {metric} in {table} under {', '.join(paths)}")
    return runs


def iqm(values: np.ndarray) -> float:
    x = np.sort(np.asarray(values, dtype=float))
    cut = int(0.25 * len(x))
    return float(x[cut:len(x) - cut].mean())


def bootstrap(values: np.ndarray, statistic, resamples: int, rng: np.random.Generator) -> tuple[float, float]:
    picks = rng.integers(len(values), size=(resamples, len(values)))
    stats = np.array([statistic(values[p]) for p in picks])
    low, high = np.percentile(stats, [2.5, 97.5])
    return float(low), float(high)


def variant_of(folder: Path) -> str | None:
    """The --variant name of a sweep trial's run folder (``runs/variant=NAME__seed=1``), or None."""
    for part in (folder.name, *(p.name for p in folder.parents)):
        if part.startswith("variant="):
            return part.split("__")[0]
    return None


def group_runs(runs: list[dict]) -> dict[tuple[str, str], list[dict]]:
    """(label, env id) -> runs: the runs of one file on one env, split by their sweep variant if they have one,
    else by the settings that differ among its runs on some env. Those settings label the file's runs on every
    env, so that a group keeps its name across envs (its runs on a game where it ran alone too)."""
    buckets: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for run in runs:
        buckets[(run["config"].get("exp_name", "?"), run["config"].get("env_id", "?"))].append(run)
    settings = {id(r): {k: json.dumps(v) for k, v in r["config"].items() if k not in IGNORED} for r in runs}
    differing: dict[str, set[str]] = defaultdict(set)  # file -> settings that split its runs on some env
    for (name, _), members in buckets.items():
        if all(variant_of(r["folder"]) for r in members):
            continue
        # a setting that some runs' configs lack (written before the flag existed) does not split a group
        shared = set.intersection(*(set(settings[id(r)]) for r in members))
        differing[name] |= {k for k in shared if len({settings[id(r)][k] for r in members}) > 1}
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for (name, env_id), members in buckets.items():
        variants = [variant_of(r["folder"]) for r in members]
        if all(variants):  # a named ablation: its names say what differs
            for run, variant in zip(members, variants, strict=True):
                groups[(f"{name} {variant}", env_id)].append(run)
            continue
        for run in members:
            label = " ".join([name] + [f"{k}={settings[id(run)].get(k)}" for k in sorted(differing[name])])
            groups[(label, env_id)].append(run)
    return groups


def by_env_table(rows: list[dict], columns: list[str] | None) -> str:
    """One row per env, one column per group: the final evaluations' mean +- std, or - without runs."""
    known = sorted({r["group"] for r in rows})
    unknown = sorted(set(columns or []) - set(known))
    if unknown:
        raise UsageError(f"--columns names groups that have no runs: {', '.join(unknown)}; the groups are: "
                         f"{', '.join(known)}")
    columns = columns or known
    cells = {(r["env_id"], r["group"]): f"{r['mean']:.2f} +- {r['std']:.2f}" for r in rows}
    lines = ["| env | " + " | ".join(columns) + " |", "|---" * (len(columns) + 1) + "|"]
    for env_id in sorted({r["env_id"] for r in rows}):
        lines.append(f"| {env_id} | " + " | ".join(cells.get((env_id, g), "-") for g in columns) + " |")
    return "\n".join(lines) + "\n"


def load_references(path: str) -> dict:
    """The --normalize file: {"source": ..., "envs": {env_id: {"random": r, "human": h, agent: score, ...}}}, an
    agent's score one number or a list of per-run scores; each agent's becomes an array of runs."""
    try:
        refs = json.loads(Path(path).expanduser().read_text())
        envs = refs["envs"]
        for env_id, row in envs.items():
            if not float(row["human"]) > float(row["random"]):
                raise ValueError(f"{env_id}: human must be above random")
            for agent in set(row) - {"random", "human"}:
                row[agent] = np.atleast_1d(np.asarray(row[agent], dtype=float))
                if row[agent].ndim != 1 or not row[agent].size:
                    raise ValueError(f"{env_id}: {agent} must be a number or a list of numbers")
        for agent in {a for row in envs.values() for a in row} - {"random", "human"}:
            runs = {env_id: row[agent].size for env_id, row in envs.items() if agent in row}
            if len(set(runs.values())) > 1:
                raise ValueError(f"{agent} has a different number of runs per env "
                                 f"({', '.join(f'{e}: {n}' for e, n in sorted(runs.items()))})")
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as error:
        raise UsageError(f"--normalize {path}: not a scores file ({type(error).__name__}: {error}); it needs "
                         '{"envs": {"<env id>": {"random": r, "human": h, "<agent>": s or [s, ...]}}}') from None
    return refs


def reference_cell(scores: np.ndarray | None) -> str:
    """A reference agent in the per-env table: its score, or its mean over runs and how many."""
    if scores is None:
        return "-"
    return f"{scores[0]:g}" if scores.size == 1 else f"{scores.mean():.1f} ({scores.size} runs)"


def rliable_modules():
    try:
        from rliable import library, metrics
    except ImportError:
        raise UsageError('--normalize needs rliable: pip install -e ".[rliable]"') from None
    return library, metrics


def envs_to_normalize(groups: dict[tuple[str, str], list[dict]], refs: dict) -> list[str]:
    """The envs of the scores file that have runs: one line, before anything is written, if there is none or if
    a group ran one seed twice on one of them."""
    envs = sorted(e for e in refs["envs"] if any(env == e for _, env in groups))
    if not envs:
        raise UsageError(f"--normalize: none of the runs' envs is in the scores file "
                         f"({', '.join(sorted(refs['envs']))})")
    for (label, env_id), members in groups.items():
        if env_id not in envs:
            continue
        by_seed: dict[str, list[str]] = defaultdict(list)
        for m in members:
            by_seed[str(m["config"].get("seed"))].append(m["folder"].name)
        for seed, folders in by_seed.items():
            if len(folders) > 1:  # a normalized score is one number per seed
                raise UsageError(f"--normalize: {label} has {len(folders)} runs of seed {seed} on {env_id} "
                                 f"({', '.join(sorted(folders))}); give the paths of one of them")
    return envs


def across_envs(groups: dict[tuple[str, str], list[dict]], refs: dict, resamples: int, out: Path, plt) -> None:
    """Human-normalized scores per env, then rliable's IQM, optimality gap and performance profile across envs."""
    rly, metrics = rliable_modules()
    table = refs["envs"]
    envs = envs_to_normalize(groups, refs)
    agents = sorted({k for row in table.values() for k in row} - {"random", "human"})

    def normalized(env_id: str, score: float | np.ndarray) -> float | np.ndarray:
        return (score - table[env_id]["random"]) / (table[env_id]["human"] - table[env_id]["random"])

    lines = ["| env | group | scores per seed | mean +- std | human-normalized | " + " | ".join(agents)
             + " | random | human |", "|---" * (7 + len(agents)) + "|"]
    scores: dict[str, np.ndarray] = {}
    seeds_used: dict[str, list] = {}
    for label in sorted({label for label, _ in groups}):
        finals = {env: {m["config"].get("seed"): float(m["returns"][-1]) for m in groups.get((label, env), [])}
                  for env in envs}
        for env in envs:
            if finals[env]:
                values = np.array(list(finals[env].values()))
                per_seed = ", ".join(f"{finals[env][s]:.1f}" for s in sorted(finals[env], key=str))
                lines.append(f"| {env} | {label} | {per_seed} | {values.mean():.1f} +- {values.std():.1f} | "
                             f"{np.mean([normalized(env, v) for v in values]):.3f} | "
                             + " | ".join(reference_cell(table[env].get(a)) for a in agents)
                             + f" | {table[env]['random']} | {table[env]['human']} |")
        seeds = sorted(set.intersection(*(set(finals[env]) for env in envs)), key=str)
        if not seeds:
            print(f"--normalize: {label} is left out of the aggregate (no seed ran on all of {', '.join(envs)})")
            continue
        scores[label] = np.array([[normalized(env, finals[env][seed]) for env in envs] for seed in seeds])
        seeds_used[label] = seeds
    for agent in agents:
        if all(agent in table[env] for env in envs):
            scores[agent] = np.stack([normalized(env, table[env][agent]) for env in envs], axis=1)
    if not seeds_used:
        raise UsageError(f"--normalize: no group has runs with the same seed on every one of {', '.join(envs)}")
    (out.parent / f"{out.name}_normalized.md").write_text("\n".join(lines) + "\n")
    print("\n" + "\n".join(lines))

    def iqm_and_gap(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_optimality_gap(x)])

    np.random.seed(0)  # rliable draws its resamples from numpy's global generator (its random_state is not used)
    points, cis = rly.get_interval_estimates(scores, iqm_and_gap, reps=resamples)
    summary = ["| agent | runs per env | IQM [95 % CI] | optimality gap [95 % CI] |", "|---|---|---|---|"]
    result = {"envs": envs, "source": refs.get("source"), "resamples": resamples, "agents": {}}
    for name, x in scores.items():
        (iqm_point, gap), ci = points[name], cis[name]
        summary.append(f"| {name} | {x.shape[0]} | {iqm_point:.3f} [{ci[0, 0]:.3f}, {ci[1, 0]:.3f}] | "
                       f"{gap:.3f} [{ci[0, 1]:.3f}, {ci[1, 1]:.3f}] |")
        result["agents"][name] = {"seeds": seeds_used.get(name, ["published"]), "normalized": x.tolist(),
                                  "iqm": float(iqm_point), "iqm_ci": [float(ci[0, 0]), float(ci[1, 0])],
                                  "optimality_gap": float(gap), "optimality_gap_ci": [float(ci[0, 1]), float(ci[1, 1])]}
    (out.parent / f"{out.name}_across_envs.md").write_text(f"Over {', '.join(envs)}:\n\n" + "\n".join(summary) + "\n")
    (out.parent / f"{out.name}_across_envs.json").write_text(json.dumps(result, indent=1) + "\n")
    print("\n" + "\n".join(summary))

    np.random.seed(0)
    taus = np.linspace(0.0, max(2.0, max(float(x.max()) for x in scores.values()) * 1.05), 101)
    profiles, bands = rly.create_performance_profile(scores, taus, reps=resamples)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name in scores:
        line, = ax.plot(taus, profiles[name], label=f"{name} ({scores[name].shape[0]} run(s) per env)")
        ax.fill_between(taus, bands[name][0], bands[name][1], alpha=0.2, color=line.get_color())
    ax.set_xlabel("human-normalized score tau")
    ax.set_ylabel("fraction of runs with score > tau")
    ax.set_title(f"performance profile over {len(envs)} envs")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out.parent / f"{out.name}_profile.png", dpi=110)
    plt.close(fig)
    print(f"wrote {out.parent / (out.name + '_profile.png')}")


if __name__ == "__main__":
    install_one_line_errors()
    args = tyro.cli(Args)
    if args.resamples < 100:
        raise UsageError(f"--resamples must be >= 100, got {args.resamples}")
    if args.at_step is not None and args.at_step < 1:
        raise UsageError(f"--at-step must be >= 1, got {args.at_step}")
    rng = np.random.default_rng(0)
    if args.window < 1:
        raise UsageError(f"--window must be >= 1, got {args.window}")
    refs = load_references(args.normalize) if args.normalize else None
    if refs is not None:
        rliable_modules()
    groups = group_runs(find_runs(args.paths, args.metric, args.window, args.at_step))
    if refs is not None:
        envs_to_normalize(groups, refs)
    rows = []
    for (label, env_id), members in sorted(groups.items(), key=lambda item: (item[0][1], item[0][0])):
        finals = np.array([m["returns"][-1] for m in members])
        low, high = bootstrap(finals, iqm, args.resamples, rng)
        rows.append({"env_id": env_id, "group": label, "runs": len(finals),
                     "final_step": int(max(m["steps"][-1] for m in members)), "mean": float(finals.mean()),
                     "std": float(finals.std()), "iqm": iqm(finals), "iqm_ci_low": low, "iqm_ci_high": high})
    by_env = by_env_table(rows, args.columns)  # before any file is written: a bad --columns stops here
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.with_suffix(".csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    with (out.parent / f"{out.name}_runs.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["group", "env_id", "seed", "step", args.metric, "folder"])
        for (label, env_id), members in sorted(groups.items(), key=lambda item: (item[0][1], item[0][0])):
            for m in sorted(members, key=lambda m: str(m["config"].get("seed"))):
                writer.writerow([label, env_id, m["config"].get("seed"), int(m["steps"][-1]), float(m["returns"][-1]),
                                 m["folder"].name])
    lines = ["| env | group | runs | steps | mean +- std | IQM [95 % CI] |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['env_id']} | {r['group']} | {r['runs']} | {r['final_step']} | {r['mean']:.2f} +- {r['std']:.2f} "
              f"| {r['iqm']:.2f} [{r['iqm_ci_low']:.2f}, {r['iqm_ci_high']:.2f}] |" for r in rows]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    (out.parent / f"{out.name}_by_env.md").write_text(by_env)
    print("\n" + by_env, end="")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise UsageError('the curves need matplotlib; install it with: pip install -e ".[plot]"') from None
    for env_id in sorted({env for _, env in groups}):
        fig, ax = plt.subplots(figsize=(6, 4))
        for (label, env), members in sorted(groups.items()):
            if env != env_id:
                continue
            steps, values = shared_points(members)
            mean = values.mean(0)
            band = np.array([bootstrap(values[:, i], np.mean, 500, rng) for i in range(values.shape[1])])
            ax.plot(steps, mean, label=f"{label} ({len(values)} runs)")
            ax.fill_between(steps, band[:, 0], band[:, 1], alpha=0.2)
        ax.set_title(env_id)
        ax.set_xlabel("steps")
        ax.set_ylabel({"mean_return": "greedy eval return",
                       "train_return": f"training return (last {args.window} episodes)"}.get(
                           args.metric, f"greedy eval {args.metric}"))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        image = out.parent / f"{out.name}_{env_id.replace('/', '-')}.png"
        fig.savefig(image, dpi=110)
        plt.close(fig)
        print(f"wrote {image}")
    if refs is not None:
        across_envs(groups, refs, args.resamples, out, plt)
    print(f"wrote {out.with_suffix('.csv')} and {out.with_suffix('.md')}")
