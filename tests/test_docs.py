"""The front door and the documentation site: the README's length and its first code
block, its quick start run as written, every relative link of the README, the changelog
and the docs pages resolving to a file, and the strict mkdocs build."""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
SETUP_COMMANDS = ["bash scripts/main.sh", "bash scripts/test.sh"]
REGISTRY_IMPORT = "from nmpc_gym.agents.registry import"

_FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)
# [text](target) and ![alt](target); the target up to the first space or ')'
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)[^)]*\)")


def _code_blocks(text: str) -> list[tuple[str, str]]:
    """The fenced code blocks of a Markdown text, as (language, body)."""
    return [(m.group(1), m.group(2)) for m in _FENCE.finditer(text)]


def _section(text: str, heading: str) -> str:
    """The text under the Markdown heading ``heading`` (any level), up to the next heading
    of the same or a higher level."""
    m = re.search(rf"^(#+) {re.escape(heading)}\s*$", text, re.M)
    if m is None:
        raise AssertionError(f"no heading {heading!r}")
    level = len(m.group(1))
    rest = text[m.end():]
    end = re.search(rf"^#{{1,{level}}} ", rest, re.M)
    return rest[:end.start()] if end else rest


def _quick_start() -> str:
    """The Python block of the README's "Quick start"."""
    blocks = [body for lang, body in _code_blocks(_section(README.read_text(), "Quick start"))
              if lang == "python"]
    assert len(blocks) == 1, "the quick start has exactly one Python block"
    return blocks[0]


def _markdown_files() -> list[Path]:
    return [README, ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").rglob("*.md"))]


def test_readme_is_short_and_opens_with_the_two_commands() -> None:
    text = README.read_text()
    assert len(text.splitlines()) <= 300
    lang, body = _code_blocks(text)[0]
    commands = [line.split("#")[0].strip() for line in body.splitlines() if line.strip()]
    assert lang == "bash"
    assert commands == SETUP_COMMANDS
    # the title, then the block: nothing but the title comes before it
    before = text[:text.index("```")].strip()
    assert before == "# nmpc_gym"


def test_ci_runs_the_readme_test_command() -> None:
    assert "bash scripts/test.sh" in (ROOT / ".ci" / "run").read_text()


def test_quick_start_is_at_most_15_lines() -> None:
    assert len(_quick_start().strip("\n").splitlines()) <= 15


def test_quick_start_nmpc_part_runs() -> None:
    """The quick start up to the registry part: NMPC + EKF through SB3's evaluate_policy."""
    code = _quick_start()
    assert REGISTRY_IMPORT in code
    nmpc_part = code[:code.index(REGISTRY_IMPORT)]
    scope: dict = {}
    exec(compile(nmpc_part, "README.md quick start", "exec"), scope)
    mean, std = scope["evaluate_policy"](scope["nmpc"], scope["env"], n_eval_episodes=1)
    # the dense reward is in [-0.01, 1] per sample and the episode was cut at 100 steps
    assert -1.0 <= mean <= 100.0 and std == 0.0
    assert scope["env"].spec.max_episode_steps == 100


@pytest.mark.xfail(importlib.util.find_spec("nmpc_gym.agents.registry") is None,
                   reason="nmpc_gym.agents.registry (make_policy, policy_env_kwargs) is not "
                          "there yet", strict=False)
def test_quick_start_runs_whole() -> None:
    """The whole quick start, the shipped PPO through the policy registry included."""
    scope: dict = {}
    exec(compile(_quick_start(), "README.md quick start", "exec"), scope)
    assert callable(getattr(scope["ppo"], "predict", None))


def _relative_targets(path: Path) -> list[str]:
    """The relative link targets of a Markdown file, outside code blocks and spans."""
    text = _FENCE.sub("", path.read_text())
    text = re.sub(r"`[^`\n]*`", "", text)
    targets = []
    for target in _LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue  # a URL (http:, mailto:, ...) or an anchor in the same page
        targets.append(target.split("#")[0])
    return targets


def test_relative_links_resolve() -> None:
    figures = ROOT / "reports" / "figures"
    missing = []
    checked = 0
    for path in _markdown_files():
        for target in _relative_targets(path):
            checked += 1
            resolved = (path.parent / target).resolve()
            if path.parent == ROOT / "docs" and target.startswith("figures/"):
                # served from reports/figures/ by the site's hook (docs/hooks/site.py)
                resolved = figures / target.removeprefix("figures/")
            if not resolved.is_file():
                missing.append(f"{path.relative_to(ROOT)}: {target}")
    assert checked > 20, "the link pattern found the links"
    assert not missing, missing


def test_link_checker_sees_a_broken_link(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text("[ok](page.md) [gone](nowhere.md#x) `[code](x.md)` [web](https://a.b)\n")
    assert _relative_targets(page) == ["page.md", "nowhere.md"]


def test_every_docs_page_is_in_the_nav() -> None:
    nav = (ROOT / "mkdocs.yml").read_text()
    pages = [p.relative_to(ROOT / "docs").as_posix() for p in (ROOT / "docs").rglob("*.md")]
    assert pages
    assert [p for p in pages if f": {p}" not in nav] == []


def _mkdocs() -> str | None:
    exe = Path(sys.executable).with_name("mkdocs")
    return str(exe) if exe.is_file() else shutil.which("mkdocs")


@pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None or _mkdocs() is None,
                    reason="mkdocs is not installed (extra 'docs')")
def test_mkdocs_build_strict(tmp_path: Path) -> None:
    site = tmp_path / "site"
    proc = subprocess.run(
        [_mkdocs(), "build", "--strict", "--site-dir", str(site)], cwd=ROOT,
        capture_output=True, text=True, timeout=300,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert proc.returncode == 0, proc.stderr[-4000:]
    # the API reference was generated from the docstrings, and the figures were copied
    api = (site / "api" / "nmpc" / "index.html").read_text()
    assert "NMPCPolicy" in api and "for_env" in api
    # the docstrings' Sphinx roles are shown as code, not as ":func:" text (docs/hooks/site.py)
    assert "<code>solve_ocp</code>" in api
    assert not re.search(r":(mod|func|class|meth):<code>", api)
    assert (site / "figures" / "robustness.png").is_file()
    # the results page includes the README's tables
    results = (site / "results" / "index.html").read_text()
    assert "ppo-residual" in results and "--8&lt;--" not in results
