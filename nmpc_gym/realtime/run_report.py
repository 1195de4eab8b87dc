"""The report of a real-time run: :class:`RunReport` (the figures the three processes
return, as JSON-able dicts and a few lines of text) and :func:`report_as_dict`."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

__all__ = ["RunReport", "report_as_dict"]


def _granted(report: dict[str, Any] | None) -> str:
    """One process's scheduling report in a few words."""
    if not report:
        return "n/a"
    cpus = report.get("cpus")
    text = f"{report.get('policy')} on CPUs {cpus if cpus is not None else '?'}"
    refused = [what for what, key in (("affinity", "affinity_granted"),
                                      ("real-time priority", "realtime_granted"))
               if report.get(key) is False]
    return text + (f" ({' and '.join(refused)} refused)" if refused else "")


@dataclass(frozen=True)
class RunReport:
    """The figures of a run.

    Attributes
    ----------
    plant : dict or None
        The plant's figures (:func:`~nmpc_gym.realtime.plant.run_plant`), ``None`` if it
        failed.
    controller : dict or None
        The controller's (``None`` if it died or failed).
    logger : dict or None
        The logger's.
    log_path : Path
        Where the log is.
    exit_codes : dict
        Each process's exit code (negative: killed by that signal).
    errors : dict
        Tracebacks of processes that raised.
    warnings : tuple of str
        What the run warned of before it started (addresses that bind every interface,
        :meth:`~nmpc_gym.realtime.settings.Endpoints.exposed`).
    """

    plant: dict[str, Any] | None
    controller: dict[str, Any] | None
    logger: dict[str, Any] | None
    log_path: Path
    exit_codes: dict[str, int | None]
    errors: dict[str, str]
    warnings: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """Whether the plant completed its run and the log was closed."""
        return self.plant is not None and self.logger is not None and not self.errors.get(
            "plant") and not self.errors.get("logger")

    @property
    def stalled(self) -> bool:
        """Whether the controller sent no command for longer than the plant's
        ``stall_timeout`` (the command line then exits with status 3)."""
        return bool(self.plant is not None and self.plant.get("controller_stalled"))

    def all_warnings(self) -> list[str]:
        """:attr:`warnings` and, for a stalled controller, what the stall was."""
        out = list(self.warnings)
        if self.stalled:
            p = self.plant or {}
            out.append(f"the controller sent no command for {p.get('longest_silence_s'):.1f} "
                       f"s (stall timeout {p.get('stall_timeout')} s): the plant held its "
                       "last command and then applied its safe action")
        return out

    def figures(self) -> dict[str, Any]:
        """The headline figures as one JSON-able dict (the ``--json`` line)."""
        p = self.plant if self.plant is not None else {}
        c = self.controller if self.controller is not None else {}
        lg = self.logger if self.logger is not None else {}
        steps = p.get("steps")
        return {
            "env_id": p.get("env_id"),
            "policy": c.get("policy"),
            "dt_ms": None if "dt" not in p else p["dt"] * 1e3,
            "wall_dt_ms": None if "wall_dt" not in p else p["wall_dt"] * 1e3,
            "rate_scale": p.get("rate_scale"),
            "steps": steps,
            "deadline_misses": p.get("deadline_misses"),
            "deadline_miss_rate": p.get("deadline_miss_rate"),
            "late_commands": p.get("late_commands"),
            "unanswered_measurements": p.get("unanswered"),
            "latency_ms": p.get("latency_ms"),
            "solve_time_ms": p.get("solve_time_ms"),
            "compute_time_ms": p.get("compute_time_ms"),
            "plant_lateness_ms": p.get("plant_lateness_ms"),
            "plant_overruns": p.get("plant_overruns"),
            "late": p.get("late"),
            "applied_inputs": p.get("applied_inputs"),
            "plan_rows_applied": p.get("plan_rows_applied"),
            "commands_with_plan": c.get("commands_with_plan"),
            "injected_pauses": c.get("injected_pauses"),
            "logged_samples": lg.get("samples"),
            "held_steps": p.get("held_steps"),
            "safe_steps": p.get("safe_steps"),
            "safe_entries": p.get("safe_entries"),
            "episodes": p.get("episodes"),
            "terminations": p.get("terminations"),
            "rms_tracking_error": p.get("rms_tracking_error"),
            "longest_silence_s": p.get("longest_silence_s"),
            "controller_stalled": p.get("controller_stalled"),
            "caught_up_measurements": c.get("caught_up_measurements"),
            "skipped_measurements": c.get("skipped_measurements"),
            "applied_inputs_told": c.get("applied_inputs_told"),
            "lost_messages": {
                "measurements_to_controller": c.get("missing_measurements"),
                "to_logger": None if self.logger is None else sum(lg.get("lost", {}).values()),
            },
            "policy_errors": c.get("policy_errors"),
            "rejected_messages": {"plant": p.get("rejected_messages"),
                                  "controller": c.get("rejected_messages"),
                                  "logger": lg.get("rejected")},
            "implausible_sequence_numbers": c.get("implausible_sequence_numbers"),
            "dropped_connections": {"plant": p.get("dropped_connections"),
                                    "controller": c.get("dropped_connections"),
                                    "logger": lg.get("dropped_connections")},
            "scheduling": {"plant": p.get("scheduling"), "controller": c.get("scheduling")},
            "log": str(self.log_path),
            "log_complete": lg.get("complete"),
            "live_plot": lg.get("live_plot"),
            "exit_codes": self.exit_codes,
            "errors": {k: v.strip().splitlines()[-1] for k, v in self.errors.items()},
            "warnings": self.all_warnings(),
        }

    def format(self) -> str:
        """The figures as a few lines of text."""
        f = self.figures()
        if self.plant is None:
            lines = ["real-time run FAILED"]
            lines += [f"  {k}: {v}" for k, v in f["errors"].items()]
            lines.append(f"log                  {f['log']}")
            return "\n".join(lines)

        def ms(d: dict[str, Any] | None, keys: tuple[str, ...] = ("p50", "p99", "max")) -> str:
            if not d or d.get("n", 0) == 0:
                return "n/a"
            return "  ".join(f"{k} {d[k]:.3f}" for k in keys)

        rej = f["rejected_messages"]
        lost = f["lost_messages"]
        lines = [
            f"real-time run: {f['env_id']}, policy {f['policy']}, "
            f"{f['wall_dt_ms']:.3f} ms per sample (env dt {f['dt_ms']:.3f} ms, "
            f"rate x{f['rate_scale']:g})",
            f"steps                {f['steps']} ({f['episodes']} episode(s), "
            f"terminations {f['terminations'] if f['terminations'] else 'none'})",
            f"deadline misses      {f['deadline_misses']} "
            f"({100 * f['deadline_miss_rate']:.2f} %): late {f['late_commands']}, "
            f"unanswered {f['unanswered_measurements']}",
            f"latency [ms]         {ms(f['latency_ms'])}",
            f"solve time [ms]      {ms(f['solve_time_ms'], ('p50', 'p99'))}",
            f"compute time [ms]    {ms(f['compute_time_ms'], ('p50', 'p99'))}",
            f"plant lateness [ms]  {ms(f['plant_lateness_ms'], ('p99', 'max'))}  "
            f"(overruns {f['plant_overruns']})",
            f"applied inputs       {_applied(f)}",
            f"held / safe steps    {f['held_steps']} / {f['safe_steps']} "
            f"({f['safe_entries']} safe entries)",
            f"late measurements    {f['caught_up_measurements']} caught up, "
            f"{f['skipped_measurements']} skipped (controller); applied inputs told to "
            f"the policy {f['applied_inputs_told']}",
            f"lost messages        {lost['measurements_to_controller']} to the controller, "
            f"{lost['to_logger']} to the logger",
            f"rejected messages    plant {rej['plant']}, controller {rej['controller']}, "
            f"logger {rej['logger']}",
            f"scheduling           plant {_granted(f['scheduling']['plant'])}, "
            f"controller {_granted(f['scheduling']['controller'])}",
            f"controller silence   longest {_seconds(f['longest_silence_s'])}"
            f"{' (STALLED)' if f['controller_stalled'] else ''}",
            f"log                  {f['log']} "
            f"({'complete' if f['log_complete'] else 'INCOMPLETE'})",
        ]
        if f["live_plot"] not in (None, "off"):
            lines.append(f"live plot            {f['live_plot']}")
        for role, err in f["errors"].items():
            lines.append(f"error ({role})        {err}")
        lines += [f"warning              {w}" for w in f["warnings"]]
        return "\n".join(lines)


def _applied(f: dict[str, Any]) -> str:
    """Which inputs the plant applied, in a few words: ``command 1490, plan 9 (rows
    1-9), hold 0, safe 1 (late: plan; 3 injected pauses)``."""
    counts = f.get("applied_inputs")
    if not counts:
        return "n/a"
    text = ", ".join(f"{k} {v}" for k, v in counts.items())
    rows = [int(r) for r in (f.get("plan_rows_applied") or {})]
    if rows:
        text = text.replace("plan ", f"plan (rows {min(rows)}-{max(rows)}) ", 1)
    notes = [f"late: {f.get('late')}"]
    if f.get("injected_pauses"):
        notes.append(f"{f['injected_pauses']} injected pause(s)")
    return f"{text} ({'; '.join(notes)})"


def _seconds(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f} s"



def report_as_dict(report: RunReport) -> dict[str, Any]:
    """All of a report as JSON-able dicts (figures plus each process's own)."""
    d = asdict(report)
    d["log_path"] = str(report.log_path)
    return d

