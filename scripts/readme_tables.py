"""Print the README's result tables from a leaderboard's JSON (default
``reports/leaderboard.json``), so that the README's figures are the board's.

    python scripts/readme_tables.py [reports/leaderboard.json] [--write README.md]

Prints (Markdown) the default-scenario table (every agent, ranked as on the board), the
every-scenario table (the NMPC variants, the baseline and the best RL agent per cell, and
which agent is first) and the mixes' table (each mix of NMPC and learning against NMPC +
adaptive EKF on the ``unmodelled`` and ``default`` scenarios), then one line per shipped
RL agent with its ratio to the zero policy on the default scenario (the ">= 5x zero"
check).

``--write FILE`` replaces the three tables in ``FILE`` (the README's "Headline results")
between the marker comments ``<!-- --8<-- [start:default-table] -->`` /
``<!-- --8<-- [end:default-table] -->`` and the same with ``scenario-table`` and
``mix-table``, instead of
printing them (the markers are also the snippet sections that the documentation site's
results page includes, so the site shows the same tables).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

NMPC_COLUMNS = ("nmpc", "nmpc-adaptive", "nmpc-cg", "baseline")


def _g(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"


def _ci(ci) -> str:
    return f"[{ci[0]:.2g}, {ci[1]:.2g}]"


def default_table(board: dict) -> str:
    """The default-scenario table: every agent of every env, in the board's rank order."""
    entries = board["entries"]
    rows = ["| env | agent | tracking-RMSE IQM [95 % CI] | completed | / NMPC+EKF | score |",
            "|---|---|---|---|---|---|"]
    for env in dict.fromkeys(e["env"] for e in entries):
        for e in (x for x in entries if x["env"] == env and x["scenario"] == "default"):
            seeds = f" (seeds {e['training_seeds']})" if e["training_seeds"] else ""
            rows.append(f"| {env.split('/')[-1]} | {e['agent']}{seeds} | "
                        f"{_g(e['tracking_rmse'])} {_ci(e['tracking_rmse_ci'])} "
                        f"{e['error_unit']} | {e['completed']}/{e['episodes']} | "
                        f"{_g(e['ratio_to_nmpc'])} | {_g(e['score'])} |")
    return "\n".join(rows)


def scenario_table(board: dict) -> str:
    """The every-scenario table: the NMPC variants, the baseline, the best RL agent and
    the first agent per env and scenario."""
    entries = board["entries"]
    rows = ["| env | scenario | " + " | ".join(NMPC_COLUMNS) + " | best RL agent | first |",
            "|---|---|" + "---|" * len(NMPC_COLUMNS) + "---|---|"]
    for env in dict.fromkeys(e["env"] for e in entries):
        for sc in dict.fromkeys(e["scenario"] for e in entries):
            cell = {e["agent"]: e for e in entries if e["env"] == env and e["scenario"] == sc}
            if not cell:
                continue
            # the board's rank (terminations first, then tracking-RMSE IQM)
            first = min(cell.values(), key=lambda e: e["rank"])
            rl = [e for e in cell.values() if e["kind"] == "rl"]
            best = min(rl, key=lambda e: e["rank"]) if rl else None
            cols = [_g(cell[a]["tracking_rmse"]) if a in cell else "-" for a in NMPC_COLUMNS]
            rl_text = (f"{best['agent']} {_g(best['tracking_rmse'])} ({best['completed']}/"
                       f"{best['episodes']})") if best else "-"
            rows.append(f"| {env.split('/')[-1]} | {sc} | " + " | ".join(cols)
                        + f" | {rl_text} | {first['agent']} |")
    return "\n".join(rows)


def mix_table(board: dict) -> str:
    """The mixes against NMPC + adaptive EKF, one row per env and mix: on the
    ``unmodelled`` and the ``default`` scenario its RMSE IQM with interval, NMPC + adaptive
    EKF's, and the episodes where the mix is better."""
    head = ("mix IQM [95 % CI]", "nmpc-adaptive", "better")
    rows = ["| env | mix | " + " | ".join(f"unmodelled: {h}" for h in head) + " | "
            + " | ".join(f"default: {h}" for h in head) + " |", "|---|---|" + "---|" * 6]
    mixes = board.get("mixes", [])
    cell = {(m["env"], m["agent"], m["scenario"]): m for m in mixes}

    def part(m) -> str:
        if m is None:
            return "- | - | -"
        return (f"{_g(m['rmse'])} {_ci(m['rmse_ci'])} | {_g(m['adaptive_rmse'])} "
                f"{_ci(m['adaptive_rmse_ci'])} | {m['better_episodes']}/{m['episodes']}")

    for env, agent in dict.fromkeys((m["env"], m["agent"]) for m in mixes):
        rows.append(f"| {env.split('/')[-1]} | {agent} | "
                    f"{part(cell.get((env, agent, 'unmodelled')))} | "
                    f"{part(cell.get((env, agent, 'default')))} |")
    return "\n".join(rows)


def zero_ratios(board: dict) -> str:
    """One line per shipped RL agent: its RMSE ratio to the zero policy (default scenario)."""
    entries = board["entries"]
    lines = []
    for env in dict.fromkeys(e["env"] for e in entries):
        cell = {e["agent"]: e for e in entries if e["env"] == env and e["scenario"] == "default"}
        zero = cell.get("zero")
        if zero is None:
            continue
        for e in cell.values():
            if e["kind"] == "rl":
                ratio = zero["tracking_rmse"] / e["tracking_rmse"]
                lines.append(f"{env.split('/')[-1]} {e['agent']} seeds {e['training_seeds']}: "
                             f"{ratio:.1f}x zero, {e['completed']}/{e['episodes']} completed, "
                             f"{_g(e['ratio_to_nmpc'])}x NMPC+EKF")
    return "\n".join(lines)


def replace_between_markers(text: str, name: str, table: str) -> str:
    """``text`` with what lies between the markers of section ``name`` replaced by
    ``table``; ``ValueError`` when the markers are missing or out of order."""
    start, end = f"<!-- --8<-- [start:{name}] -->", f"<!-- --8<-- [end:{name}] -->"
    i, j = text.find(start), text.find(end)
    if i < 0 or j < i:
        raise ValueError(f"the markers {start!r} ... {end!r} are missing or out of order; "
                         "put them around the table to be written")
    return text[:i + len(start)] + "\n" + table + "\n" + text[j:]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("board", nargs="?", type=Path, default=Path("reports/leaderboard.json"),
                   help="the leaderboard's JSON (default: %(default)s)")
    p.add_argument("--write", type=Path, default=None, metavar="FILE",
                   help="replace the tables between their markers in FILE (e.g. README.md)")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    board = json.loads(args.board.read_text(encoding="utf-8"))
    if args.write is None:
        print(default_table(board), scenario_table(board), mix_table(board), zero_ratios(board),
              sep="\n\n")
        return
    text = args.write.read_text(encoding="utf-8")
    text = replace_between_markers(text, "default-table", default_table(board))
    text = replace_between_markers(text, "scenario-table", scenario_table(board))
    text = replace_between_markers(text, "mix-table", mix_table(board))
    args.write.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
