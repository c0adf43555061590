"""The evaluation's figures (the paper's Fig. 4a-c) and its terminal table, from ``eval.py``'s
results payload (``results[size][system]["metrics"][metric] = {"mean", "ci95"}``)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from mars_jax.evaluate.evaluation import SYSTEMS  # noqa: E402

STYLE = {
    "greedy-1": "o--",
    "rl-1": "s--",
    "greedy-k": "^-",
    "MARS-k": "D-",
    "MARS-k-alone": "d:",
    "coord-greedy-k": "v-",
}
RATIOS = ("coverage", "overlap", "time_vs_greedy_1", "time_per_maze_s", "reward_vs_greedy_1")  # no interval


def _write(fig, path: str | Path) -> Path:
    """Lay out, write and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def _label(name: str, payload: dict) -> str:
    return name.replace("-k", f"-{payload['args']['agents']}")


def _series(payload: dict, system: str, metric: str):
    sizes, means, halves = [], [], []
    for size, systems in payload["results"].items():
        if system in systems and metric in systems[system]["metrics"]:
            s = systems[system]["metrics"][metric]
            sizes.append(int(size))
            means.append(s["mean"])
            halves.append(s["ci95"])
    return sizes, means, halves


def _save(fig, ax, path: str | Path, xlabel: str, ylabel: str, title: str) -> Path:
    """Label, grid, legend and write a one-panel figure."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return _write(fig, path)


def fig4a_reward(payload: dict, path: str | Path) -> Path:
    """Total reward (sum over agents) against maze size, one line per system, 95% bars."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for name in SYSTEMS:
        x, y, e = _series(payload, name, "reward")
        if x:
            ax.errorbar(x, y, yerr=e, fmt=STYLE[name], capsize=3, label=_label(name, payload))
    return _save(
        fig,
        ax,
        path,
        "maze side L (cells)",
        "total reward (new squares - steps)",
        "Fig. 4a: reward vs maze size",
    )


def fig4b_time(payload: dict, path: str | Path) -> Path:
    """Time normalised to greedy-1: exploration time (makespan) and compute time per maze."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, metric, title in (
        (axes[0], "makespan", "exploration time (makespan) / greedy-1"),
        (axes[1], "time_per_maze_s", "compute time per maze / greedy-1"),
    ):
        for name in SYSTEMS:
            x, y, _ = _series(payload, name, metric)
            base_x, base, _ = _series(payload, "greedy-1", metric)
            ref = dict(zip(base_x, base, strict=True))
            if x:
                ax.plot(
                    x,
                    [v / ref[s] for s, v in zip(x, y, strict=True)],
                    STYLE[name],
                    label=_label(name, payload),
                )
        ax.set_xlabel("maze side L (cells)")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("relative to greedy-1")
    axes[0].legend()
    fig.suptitle("Fig. 4b: time normalised to greedy-1")
    return _write(fig, path)


def fig4c_agents(payload: dict, path: str | Path) -> Path:
    """MARS total reward against the number of agents, one line per size."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for size, by_k in payload["k_sweep"].items():
        ks = sorted(int(k) for k in by_k)
        y = [by_k[str(k)]["metrics"]["reward"]["mean"] for k in ks]
        e = [by_k[str(k)]["metrics"]["reward"]["ci95"] for k in ks]
        ax.errorbar(ks, y, yerr=e, fmt="D-", capsize=3, label=f"L={size}")
    return _save(fig, ax, path, "agents k", "MARS total reward", "Fig. 4c: MARS reward vs number of agents")


def coverage_vs_makespan(payload: dict, path: str | Path) -> Path:
    """The swarm map's coverage against the makespan (mean over mazes of the makespan at each
    5% level), one panel per size and one line per system: how soon each system knows the maze."""
    sizes = list(payload["results"])
    fig, axes = plt.subplots(1, len(sizes), figsize=(5 * len(sizes), 4), squeeze=False)
    for ax, size in zip(axes[0], sizes, strict=True):
        for name, res in payload["results"][size].items():
            curve = res.get("coverage_curve")
            if curve and curve["levels"]:
                style = STYLE.get(name, "-")
                ax.plot(curve["makespan"], curve["levels"], style, markersize=3, label=_label(name, payload))
        ax.set_xlabel("makespan (steps of the busiest agent)")
        ax.set_title(f"L={size}", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("share of FREE cells known to the swarm")
    fig.suptitle("coverage vs makespan (mean over mazes)")
    return _write(fig, path)


def terminal_table(payload: dict) -> str:
    """A Markdown table: mean +- 95% of the main metrics per size and system."""
    cols = [
        ("reward", "reward"),
        ("steps", "steps"),
        ("makespan", "makespan"),
        ("decisions", "decisions"),
        ("coverage", "coverage"),
        ("makespan_50", "makespan to 50%"),
        ("makespan_80", "makespan to 80%"),
        ("overlap", "overlap"),
        ("global_calls", "global calls"),
        ("fallbacks", "fallbacks"),
        ("time_per_maze_s", "s / maze"),
        ("time_vs_greedy_1", "time / greedy-1"),
        ("reward_vs_greedy_1", "reward / greedy-1"),
    ]
    lines = ["| L | system | " + " | ".join(h for _, h in cols) + " |", "|---|---|" + "---|" * len(cols)]
    for size, systems in payload["results"].items():
        base = systems.get("greedy-1", {}).get("metrics", {}).get("reward", {}).get("mean")
        for name, res in systems.items():
            cells = []
            for key, _ in cols:
                s = res["metrics"].get(key)
                if key == "reward_vs_greedy_1" and base:
                    s = {"mean": res["metrics"]["reward"]["mean"] / base}
                if s is None:
                    cells.append("")
                elif key in RATIOS:
                    cells.append(f"{s['mean']:.3g}")
                else:
                    cells.append(f"{s['mean']:.1f} ± {s['ci95']:.1f}")
            lines.append(f"| {size} | {_label(name, payload)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def learning_curve(
    rows: list[dict],
    panels: list[tuple],
    path: str | Path,
    title: str,
    x: str = "env_steps",
    x_scale: float = 1e6,
    x_label: str = "env steps (millions)",
    ncols: int | None = None,
    markers: tuple[str, ...] = (),
) -> Path | None:
    """The learning-curve figure of a run's log rows (``train.py``'s ``metrics.jsonl``, the
    examples' logs): one panel per ``(key, title)`` or ``(key, title, dotted_key)`` of
    ``panels``, ``rows[i][x] / x_scale`` on the x axis; a ``dotted_key`` series is drawn dotted
    on its panel, keys in ``markers`` with points (sparse series such as a validation score).
    Missing and None values are skipped. None when there are no rows."""
    if not rows:
        return None
    xs = np.array([r[x] for r in rows], float) / x_scale
    series = lambda k: np.array([np.nan if r.get(k) is None else r[k] for r in rows], float)
    ncols = ncols or len(panels)
    nrows = -(-len(panels) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.5 * ncols, 3.3 * nrows), sharex=True, squeeze=False)
    for ax, (key, panel_title, *dotted) in zip(axes.flat, panels, strict=False):
        for k, style in [(key, "o-" if key in markers else "-"), *((d, ":") for d in dotted)]:
            y = series(k)
            keep = ~np.isnan(y)
            ax.plot(xs[keep], y[keep], style, color="tab:blue", lw=1.2 if style != ":" else 1.0, ms=3)
        ax.set_title(panel_title, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel(x_label)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    fig.suptitle(title, fontsize=10)
    return _write(fig, path)


def seed_curves(results: dict[str, list[dict]], labels: dict[str, str], path: str | Path, title: str) -> Path:
    """Validation curves of several variants, each the mean over its seeds' runs with the
    seeds' range shaded (``results[variant]`` = runs with ``"curve"`` [[env_steps, ratio], ...])."""
    fig, ax = plt.subplots(figsize=(9, 5))
    for name, runs in results.items():
        curves = [np.asarray(r["curve"], float) for r in runs if r["curve"]]
        if not curves:
            continue
        n = min(len(c) for c in curves)
        xs = curves[0][:n, 0] / 1e6
        y = np.stack([c[:n, 1] for c in curves])
        (line,) = ax.plot(xs, y.mean(0), "o-", ms=3, lw=1.3, label=labels.get(name, name))
        if len(curves) > 1:
            ax.fill_between(xs, y.min(0), y.max(0), color=line.get_color(), alpha=0.15)
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("env steps (millions)")
    ax.set_ylabel("validation rl-1 / greedy-1 reward (32 mazes)")
    ax.set_ylim(bottom=max(ax.get_ylim()[0], -0.5))
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    return _write(fig, path)
