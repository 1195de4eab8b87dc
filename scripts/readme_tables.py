"""Print the README's result tables from a leaderboard's JSON (default
``reports/leaderboard.json``), so that the README's figures are the board's.

    python scripts/readme_tables.py [reports/leaderboard.json]

Prints (Markdown) the default-scenario table (every agent, ranked as on the board) and
the every-scenario table (the NMPC variants, the baseline and the best RL agent per
cell, and which agent is first), then one line per shipped RL agent with its ratio to
the zero policy on the default scenario (the ">= 5x zero" check).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

NMPC_COLUMNS = ("nmpc", "nmpc-adaptive", "nmpc-cg", "baseline")


def _g(x: float | None) -> str:
    return "-" if x is None else f"{x:.3g}"


def _ci(ci) -> str:
    return f"[{ci[0]:.2g}, {ci[1]:.2g}]"


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    path = Path(argv[0] if argv else "reports/leaderboard.json")
    board = json.loads(path.read_text(encoding="utf-8"))
    entries = board["entries"]
    envs = list(dict.fromkeys(e["env"] for e in entries))
    scenarios = list(dict.fromkeys(e["scenario"] for e in entries))

    print("| env | agent | tracking-RMSE IQM [95 % CI] | completed | / NMPC+EKF | score |")
    print("|---|---|---|---|---|---|")
    for env in envs:
        for e in (x for x in entries if x["env"] == env and x["scenario"] == "default"):
            seeds = f" (seeds {e['training_seeds']})" if e["training_seeds"] else ""
            print(f"| {env.split('/')[-1]} | {e['agent']}{seeds} | {_g(e['tracking_rmse'])} "
                  f"{_ci(e['tracking_rmse_ci'])} {e['error_unit']} | {e['completed']}/"
                  f"{e['episodes']} | {_g(e['ratio_to_nmpc'])} | {_g(e['score'])} |")
    print()
    print("| env | scenario | " + " | ".join(NMPC_COLUMNS) + " | best RL agent | first |")
    print("|---|---|" + "---|" * len(NMPC_COLUMNS) + "---|---|")
    for env in envs:
        for sc in scenarios:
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
            print(f"| {env.split('/')[-1]} | {sc} | " + " | ".join(cols)
                  + f" | {rl_text} | {first['agent']} |")
    print()
    for env in envs:
        cell = {e["agent"]: e for e in entries if e["env"] == env and e["scenario"] == "default"}
        zero = cell.get("zero")
        if zero is None:
            continue
        for e in cell.values():
            if e["kind"] == "rl":
                ratio = zero["tracking_rmse"] / e["tracking_rmse"]
                print(f"{env.split('/')[-1]} {e['agent']} seeds {e['training_seeds']}: "
                      f"{ratio:.1f}x zero, {e['completed']}/{e['episodes']} completed, "
                      f"{_g(e['ratio_to_nmpc'])}x NMPC+EKF")


if __name__ == "__main__":
    main()
