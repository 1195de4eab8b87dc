"""Figures and documents of the leaderboard: markdown, self-contained HTML and JSON.

:func:`write_reports` takes the leaderboard dict built by :mod:`nmpc_gym.evaluation.leaderboard`
(its schema is documented there) and writes ``leaderboard.md``, ``leaderboard.html``
(every figure embedded as a base64 PNG, so the file opens anywhere on its own) and
``leaderboard.json``. The figure functions draw with matplotlib's object API (no pyplot);
the paper-style episode figures come from :mod:`nmpc_gym.evaluation.plots`. matplotlib is imported
when a figure is drawn (``pip install 'nmpc_gym[report]'``); the documents need nothing.
"""

from __future__ import annotations

import base64
import html
import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from nmpc_gym.evaluation.metrics import SOLVE_TIME_BINS
from nmpc_gym.evaluation.plots import figure_class

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "SCORE_TEXT",
    "figure_png",
    "gap_rows",
    "plot_learning_curves",
    "plot_scenario_gap",
    "plot_solver_times",
    "render_html",
    "render_markdown",
    "summary_tables",
    "table_rows",
    "inline_html",
    "write_reports",
]

ALGO_COLORS = {"ppo": "C0", "sac": "C1", "td3": "C2"}


def figure_png(fig: Figure, dpi: int = 100) -> bytes:
    """``fig`` as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


# ---------------------------------------------------------------------------- figures
def _agent_style(agent: str) -> dict[str, Any]:
    """Colour by algorithm, dashed for a variant (``ppo-residual``) or a user's model."""
    algo = agent.split(":")[0].split("-")[0]
    variant = agent != algo
    return {"color": ALGO_COLORS.get(algo), "ls": "--" if variant else "-"}


def plot_learning_curves(curves: Mapping[str, Mapping[str, Mapping[str, Sequence[float]]]]
                         ) -> Figure:
    """Evaluation return over training steps, one panel per env and one line per agent:
    ``curves[env_id][agent]`` has ``timesteps`` (a common grid) and ``mean``, ``min`` and
    ``max`` over the agent's training seeds (the band), and ``seeds``. The returns are
    per sample of ``dt`` (the leaderboard multiplies the evaluation returns of an agent
    with ``control_steps`` n, whose step reward is the mean of its n samples', by n)."""
    envs = list(curves)
    fig = figure_class()(figsize=(4.2 * max(len(envs), 1), 3.4), layout="constrained")
    axes = fig.subplots(1, max(len(envs), 1), squeeze=False)[0]
    for ax, env_id in zip(axes, envs):
        for agent, c in curves[env_id].items():
            t = np.asarray(c["timesteps"], dtype=float)
            m = np.asarray(c["mean"], dtype=float)
            style = _agent_style(agent)
            n = len(c.get("seeds", [])) or 1
            ax.plot(t, m, marker="o" if t.size == 1 else None, ms=3, lw=1.4,
                    label=f"{agent.upper()} ({n} seed{'s' if n != 1 else ''})", **style)
            if n > 1:
                ax.fill_between(t, np.asarray(c["min"], dtype=float),
                                np.asarray(c["max"], dtype=float), color=style["color"],
                                alpha=0.15, lw=0)
        ax.set_title(env_id.split("/")[-1])
        ax.set_xlabel("training env steps")
        ax.set_ylabel("evaluation return (per sample of dt)")
        ts = [t for c in curves[env_id].values() for t in c["timesteps"]]
        if ts and min(ts) > 0 and max(ts) / min(ts) > 10:
            ax.set_xscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="x-small")
    fig.suptitle("RL learning curves: deterministic evaluation episodes during training\n"
                 "line: mean over training seeds, band: min to max", fontsize="medium")
    return fig


def plot_solver_times(histograms: Mapping[str, Mapping[str, Sequence[int]]],
                      deadlines: Mapping[str, float]) -> Figure:
    """Histograms of NMPC solve times per env (``histograms[env_id][agent]`` over
    :data:`SOLVE_TIME_BINS`), with the sample time as the deadline."""
    envs = list(histograms)
    fig = figure_class()(figsize=(4.2 * max(len(envs), 1), 3.2), layout="constrained")
    axes = fig.subplots(1, max(len(envs), 1), squeeze=False)[0]
    edges = SOLVE_TIME_BINS
    for ax, env_id in zip(axes, envs):
        for i, (agent, hist) in enumerate(histograms[env_id].items()):
            h = np.asarray(hist, dtype=float)
            ax.stairs(h / max(h.sum(), 1.0), edges, label=agent, color=f"C{i}", lw=1.5)
        ax.axvline(deadlines[env_id], color="k", ls="--", lw=1.0,
                   label=f"sample time {1e3 * deadlines[env_id]:g} ms")
        ax.set_xscale("log")
        ax.set_xlim(1e-5, 1.0)
        ax.set_xlabel("solve time per step [s]")
        ax.set_ylabel("fraction of steps")
        ax.set_title(env_id.split("/")[-1])
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")
    fig.suptitle("NMPC solve times (all evaluated steps, every scenario)")
    return fig


def _bar_colors(n: int) -> list[Any]:
    """``n`` distinct colours: matplotlib's default cycle, ``tab20`` beyond its 10."""
    if n <= 10:
        return [f"C{i}" for i in range(n)]
    from matplotlib import colormaps

    cmap = colormaps["tab20"]
    return [cmap(i % 20) for i in range(n)]


def plot_scenario_gap(entries: Sequence[Mapping[str, Any]], env_ids: Sequence[str],
                      scenarios: Sequence[str], agents: Sequence[str]) -> Figure:
    """Tracking-RMSE IQM (with its 95 % CI) per agent and scenario, one panel per env."""
    fig = figure_class()(figsize=(4.6 * max(len(env_ids), 1), 4.4), layout="constrained")
    axes = fig.subplots(1, max(len(env_ids), 1), squeeze=False)[0]
    colors = _bar_colors(len(agents))
    by = {(e["env"], e["scenario"], e["agent"]): e for e in entries}
    width = 0.8 / max(len(agents), 1)
    for ax, env_id in zip(axes, env_ids):
        x = np.arange(len(scenarios))
        for i, agent in enumerate(agents):
            vals, lo, hi = [], [], []
            for s in scenarios:
                e = by.get((env_id, s, agent))
                v = np.nan if e is None or e["tracking_rmse"] is None else e["tracking_rmse"]
                ci = (v, v) if e is None else e["tracking_rmse_ci"]
                vals.append(v)
                lo.append(v - ci[0] if ci[0] is not None else 0.0)
                hi.append(ci[1] - v if ci[1] is not None else 0.0)
            if np.all(np.isnan(vals)):
                continue
            ax.bar(x + (i - (len(agents) - 1) / 2) * width, vals, width, yerr=[lo, hi],
                   label=agent, color=colors[i], capsize=2)
        ax.set_xticks(x, scenarios, rotation=30, ha="right", fontsize="small")
        ax.set_yscale("log")
        unit = next((e["error_unit"] for e in entries if e["env"] == env_id), "")
        ax.set_ylabel(f"tracking RMSE IQM [{unit}]")
        ax.set_title(env_id.split("/")[-1])
        ax.grid(True, axis="y", alpha=0.3)
    # one legend for all panels, below them: inside a panel it covers bars
    legend: dict[str, Any] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(label, handle)
    if legend:
        fig.legend(legend.values(), legend.keys(), loc="outside lower center",
                   ncol=min(len(legend), 6), fontsize="small")
    fig.suptitle("Tracking error per scenario (IQM over episodes, 95 % bootstrap CI)")
    return fig


# ---------------------------------------------------------------------------- tables
def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        if not np.isfinite(v):
            return "n/a"
        return f"{v:.{digits}g}"
    return str(v)


def _ci(v: Any, ci: Sequence[Any] | None, digits: int = 3) -> str:
    if ci is None:
        return _fmt(v, digits)
    return f"{_fmt(v, digits)} [{_fmt(ci[0], digits)}, {_fmt(ci[1], digits)}]"


def _score(v: Any) -> str:
    return _fmt(v, 2)


def _completed(e: Mapping[str, Any]) -> str:
    return f"{e['completed']}/{e['episodes']}"


def _seeds(e: Mapping[str, Any]) -> str:
    seeds = e.get("training_seeds") or []
    return ", ".join(map(str, seeds)) if seeds else "-"


TABLE_HEADER = ("rank", "agent", "score [95% CI]", "tracking RMSE IQM [95% CI]",
                "tracking RMSE mean [95% CI]", "return mean [95% CI]", "completed",
                "training seeds", "terminations", "input sat. [samples]",
                "state limit [samples]", "solve p50 / p99 / max [ms]", "deadline misses")


def table_rows(entries: Sequence[Mapping[str, Any]]) -> list[list[str]]:
    """The ranked rows of one env and scenario (``entries`` already ranked)."""
    rows = []
    for e in entries:
        s = e.get("solver")
        solver = "-" if not s else (f"{1e3 * s['p50_mean']:.3g} / {1e3 * s['p99_max']:.3g} / "
                                    f"{1e3 * s['max']:.3g}")
        misses = "-" if not s else f"{s['deadline_misses']}/{s['steps']}"
        reasons = ", ".join(f"{k}: {v}" for k, v in e["termination_reasons"].items())
        rows.append([
            str(e["rank"]), e["label"],
            _ci(e.get("score"), e.get("score_ci"), 2) if e.get("score") is not None else "n/a",
            _ci(e["tracking_rmse"], e["tracking_rmse_ci"]),
            _ci(e["tracking_rmse_mean"], e["tracking_rmse_mean_ci"]),
            _ci(e["return_mean"], e["return_mean_ci"], 4),
            _completed(e), _seeds(e),
            reasons if reasons else "0",
            _fmt(e["input_saturation_steps_mean"]),
            _fmt(e["state_steps_mean"]),
            solver, misses,
        ])
    return rows


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    esc = lambda c: str(c).replace("|", "\\|")  # noqa: E731
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(esc(c) for c in r) + " |" for r in rows]
    return out


def _grouped(board: Mapping[str, Any]) -> list[tuple[str, str, list[Mapping[str, Any]]]]:
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for e in board["entries"]:
        groups.setdefault((e["env"], e["scenario"]), []).append(e)
    order = [(env, s) for env in board["envs"] for s in board["scenarios"]]
    return [(env, s, sorted(groups[(env, s)], key=lambda e: e["rank"]))
            for env, s in order if (env, s) in groups]


def summary_tables(board: Mapping[str, Any]
                   ) -> list[tuple[str, tuple[str, ...], list[list[str]]]]:
    """Per env: every agent (zero and random beside the RL agents and the controllers)
    with its normalised score and completed episodes in each scenario, ordered by its
    mean rank over the scenarios (the cells' ranking: terminations, then tracking-RMSE
    IQM): ``(env, header, rows)``."""
    out = []
    for env in board["envs"]:
        scen = [s for s in board["scenarios"]
                if any(e["env"] == env and e["scenario"] == s for e in board["entries"])]
        if not scen:
            continue
        by: dict[str, dict[str, Mapping[str, Any]]] = {}
        for e in board["entries"]:
            if e["env"] == env:
                by.setdefault(e["agent"], {})[e["scenario"]] = e
        mean_rank = {a: float(np.mean([c["rank"] for c in cells.values()]))
                     for a, cells in by.items()}
        rows = []
        for agent in sorted(by, key=lambda a: (mean_rank[a], a)):
            cells = by[agent]
            first = next(iter(cells.values()))
            row = [f"{mean_rank[agent]:.3g}", first["label"], first["kind"], _seeds(first)]
            for sc in scen:
                c = cells.get(sc)
                row.append("-" if c is None else f"{_score(c.get('score'))} · {_completed(c)}")
            rows.append(row)
        header = ("mean rank", "agent", "kind", "training seeds",
                  *(f"{sc}: score · completed" for sc in scen))
        out.append((env, header, rows))
    return out


def gap_rows(board: Mapping[str, Any]) -> list[list[str]]:
    """Per env and scenario: NMPC+EKF's and the best RL agent's tracking RMSE, its
    completed episodes, their ratio and the RL agent's normalised score."""
    rows = []
    for g in board.get("gaps", []):
        rows.append([g["env"].split("/")[-1], g["scenario"],
                     _ci(g["nmpc_rmse"], g["nmpc_rmse_ci"]), g["best_rl_label"],
                     _ci(g["best_rl_rmse"], g["best_rl_rmse_ci"]),
                     f"{g['best_rl_completed']}/{g['best_rl_episodes']}",
                     "n/a" if g["ratio"] is None else f"{g['ratio']:.3g}x",
                     _ci(g["score"], g["score_ci"], 2) if g["score"] is not None else "n/a",
                     "yes" if g["closes_gap"] else "no"])
    return rows


def mix_rows(board: Mapping[str, Any]) -> list[list[str]]:
    """Per env, scenario and mix of NMPC and learning: its RMSE against NMPC + adaptive
    EKF's and the episodes where it is better."""
    return [[m["env"].split("/")[-1], m["scenario"], m["label"], _ci(m["rmse"], m["rmse_ci"]),
             _ci(m["adaptive_rmse"], m["adaptive_rmse_ci"]),
             "n/a" if m["ratio"] is None else f"{m['ratio']:.3g}x",
             f"{m['better_episodes']}/{m['episodes']}",
             f"{m['completed']}/{m['agent_episodes']}"] for m in board.get("mixes", [])]


MIX_HEADER = ("env", "scenario", "mix", "its RMSE IQM", "NMPC+adaptive EKF RMSE IQM",
              "ratio", "episodes better", "completed")
MIX_TEXT = ("The mixes of NMPC and learning (docs/mixed.md) against NMPC + adaptive EKF on "
            "the same episodes; 'episodes better': episodes (seeds) where the mix's RMS "
            "error, averaged over its training seeds, is below NMPC + adaptive EKF's. "
            "nmpc-learned and nmpc-learned-nf run the model learned from data of each "
            "scenario's plant (the "
            "default plant's where a scenario changes only disturbance or noise; the "
            "unmodelled sweep the size-1 model); nmpc-residual, nmpc-tuned and "
            "nmpc-distilled were trained or tuned on the default plant only, as the RL "
            "agents.")


GAP_HEADER = ("env", "scenario", "NMPC+EKF RMSE IQM", "best RL agent", "its RMSE IQM",
              "its completed", "its RMSE / NMPC+EKF's", "its score [95% CI]",
              "closes the gap")

SCORE_TEXT = (
    "Normalised score per env and scenario: score = log(RMSE_zero / RMSE_agent) / "
    "log(RMSE_zero / RMSE_NMPC), with the tracking-RMSE IQMs of the agent, of the zero "
    "policy (action 0) and of NMPC+EKF (Gauss-Newton) in that cell. 0 = no better than "
    "doing nothing, 1 = as good as NMPC+EKF, above 1 = better than NMPC+EKF, below 0 = "
    "worse than doing nothing. It is taken on a log scale because the errors span "
    "decades (a 10x smaller error than the zero policy's is the same step wherever it "
    "lies). The zero and random policies are ranked beside the RL agents, so that an RL "
    "agent's ratio to a do-nothing policy is not read as a result. Completed: episodes "
    "that reached the time limit, over all training seeds; an episode that ends early "
    "has its RMSE over the samples before its end (the zero policy's too), which is why "
    "the ranking puts terminations first."
)
NO_RL_TEXT = ("No RL agent was evaluated (none is shipped in the zoo for these envs; see "
              "the notes), so there is no gap to report.")


def render_markdown(board: Mapping[str, Any]) -> str:
    """The leaderboard as markdown (figures referenced from ``figures/``)."""
    m = board["meta"]
    lines = [
        "# nmpc_gym leaderboard: NMPC + EKF, classical baselines and RL agents",
        "",
        f"nmpc_gym {m['versions']['nmpc_gym']} · {m['date']} · {m['machine']}",
        "",
        f"Command: `{m['command']}` ({m['wall_time_s']:.0f} s; {m['episodes_reused']} of "
        f"{m['episodes_total']} episodes reused from the results file)"
        + (" — **quick run** (few, short episodes)" if m["quick"] else ""),
        "",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in m["versions"].items()),
        "",
        board["method"],
        "",
        *(["Notes:", "", *[f"- {n}" for n in m["notes"]], ""] if m.get("notes") else []),
        "## Normalised scores",
        "",
        SCORE_TEXT,
        "",
    ]
    for env, header, rows in summary_tables(board):
        lines += [f"### {env}", "", *_md_table(header, rows), ""]
    gaps = gap_rows(board)
    lines += [
        "## The best RL agent against NMPC + EKF",
        "",
        *(_md_table(GAP_HEADER, gaps) if gaps else [NO_RL_TEXT]),
        "",
        *[f"- {f}" for f in board.get("findings", [])],
        "",
    ]
    mixes = mix_rows(board)
    if mixes:
        lines += ["## Mixes of NMPC and learning against NMPC + adaptive EKF", "", MIX_TEXT,
                  "", *_md_table(MIX_HEADER, mixes), ""]
    for env, scenario, entries in _grouped(board):
        unit = entries[0]["error_unit"]
        sc = board["scenario_descriptions"][scenario]
        lines += [f"## {env} — {scenario} (errors in {unit})", "", f"Scenario: {sc}.", "",
                  *_md_table(TABLE_HEADER, table_rows(entries)), ""]
    lines += ["## Figures", ""]
    for fig in board["figures"]:
        lines += [f"### {fig['title']}", "", f"![{fig['title']}]({fig['path']})", ""]
    lines += ["## Agents", "", *_md_table(("agent", "env", "details"), [
        [a["agent"], a["env"].split("/")[-1], a["details"]] for a in board["agents"]]), ""]
    return "\n".join(lines)


def inline_html(text: Any) -> str:
    """``text`` escaped for HTML, its markdown code spans (```x```) as ``<code>x</code>``
    (the report's texts are written for the markdown report; an unpaired backtick stays)."""
    parts = str(text).split("`")
    if len(parts) % 2 == 0:  # an odd number of backticks: the last one is no code span
        parts[-2:] = [parts[-2] + "`" + parts[-1]]
    return "".join(f"<code>{html.escape(p)}</code>" if i % 2 else html.escape(p)
                   for i, p in enumerate(parts))


def render_html(board: Mapping[str, Any], images: Mapping[str, bytes]) -> str:
    """The leaderboard as one self-contained HTML page; ``images`` maps each figure's
    ``path`` to its PNG bytes (embedded as base64 data URIs)."""
    m = board["meta"]
    e = inline_html

    def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
        head = "".join(f"<th>{e(h)}</th>" for h in header)
        body = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in rows)
        return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"

    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<title>nmpc_gym leaderboard</title><style>",
        "body{font-family:sans-serif;max-width:1400px;margin:1em auto;padding:0 1em}"
        "table{border-collapse:collapse;margin:.5em 0 1.5em;font-size:13px}"
        "td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}"
        "td:nth-child(2),th:nth-child(2){text-align:left}"
        "img{max-width:100%;border:1px solid #eee}code{background:#f4f4f4}",
        "</style></head><body>",
        "<h1>nmpc_gym leaderboard: NMPC + EKF, classical baselines and RL agents</h1>",
        f"<p>nmpc_gym {e(m['versions']['nmpc_gym'])} · {e(m['date'])} · {e(m['machine'])}</p>",
        f"<p>Command: <code>{e(m['command'])}</code> ({m['wall_time_s']:.0f} s; "
        f"{m['episodes_reused']} of {m['episodes_total']} episodes reused from the results "
        "file)"
        + (" — <b>quick run</b>" if m["quick"] else "") + "</p>",
        "<p>Versions: " + e(", ".join(f"{k} {v}" for k, v in m["versions"].items())) + "</p>",
        f"<p>{e(board['method'])}</p>",
        *(["<p>Notes:</p><ul>" + "".join(f"<li>{e(n)}</li>" for n in m["notes"]) + "</ul>"]
          if m.get("notes") else []),
        "<h2>Normalised scores</h2>", f"<p>{e(SCORE_TEXT)}</p>",
    ]
    for env_id, header, rows in summary_tables(board):
        parts += [f"<h3>{e(env_id)}</h3>", table(header, rows)]
    gaps = gap_rows(board)
    parts += ["<h2>The best RL agent against NMPC + EKF</h2>",
              table(GAP_HEADER, gaps) if gaps else f"<p>{e(NO_RL_TEXT)}</p>",
              "<ul>" + "".join(f"<li>{e(f)}</li>" for f in board.get("findings", []))
              + "</ul>"]
    mixes = mix_rows(board)
    if mixes:
        parts += ["<h2>Mixes of NMPC and learning against NMPC + adaptive EKF</h2>",
                  f"<p>{e(MIX_TEXT)}</p>", table(MIX_HEADER, mixes)]
    for env, scenario, entries in _grouped(board):
        parts += [f"<h2>{e(env)} — {e(scenario)} (errors in {e(entries[0]['error_unit'])})</h2>",
                  f"<p>Scenario: {e(board['scenario_descriptions'][scenario])}.</p>",
                  table(TABLE_HEADER, table_rows(entries))]
    parts.append("<h2>Figures</h2>")
    for fig in board["figures"]:
        data = base64.b64encode(images[fig["path"]]).decode("ascii")
        parts += [f"<h3>{e(fig['title'])}</h3>",
                  f"<img class='figure' alt='{e(fig['title'])}' "
                  f"src='data:image/png;base64,{data}'>"]
    parts += ["<h2>Agents</h2>", table(("agent", "env", "details"), [
        [a["agent"], a["env"].split("/")[-1], a["details"]] for a in board["agents"]])]
    parts.append("</body></html>")
    return "\n".join(parts)


def write_reports(board: Mapping[str, Any], images: Mapping[str, bytes], out: Path
                  ) -> dict[str, Path]:
    """Write the figures (under ``out``, at each figure's ``path``), ``leaderboard.md``,
    ``leaderboard.html`` and ``leaderboard.json``; returns the paths."""
    out.mkdir(parents=True, exist_ok=True)
    for rel, png in images.items():
        p = out / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(png)
    paths = {"md": out / "leaderboard.md", "html": out / "leaderboard.html",
             "json": out / "leaderboard.json"}
    paths["md"].write_text(render_markdown(board), encoding="utf-8")
    paths["html"].write_text(render_html(board, images), encoding="utf-8")
    paths["json"].write_text(json.dumps(board, indent=1) + "\n", encoding="utf-8")
    return paths
