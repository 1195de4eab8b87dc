"""mkdocs hooks of the documentation site.

- The leaderboard's figures (``reports/figures/*.png``, written by the main job) are served
  under ``figures/`` of the site, so the pages show the committed figures without a copy
  of them in ``docs/``.
- The Sphinx roles of the docstrings (``:class:`~nmpc_gym.x.Y```, ``:func:``, ...), which
  mkdocstrings leaves as text, are shown as the code they name (``Y``, or the full path
  without ``~``)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

_ROLE = re.compile(r":(?:py:)?(?:mod|func|class|meth|attr|data|exc|obj|const):"
                   r"<code>(~?)([^<]*)</code>")
FIGURES = Path(__file__).resolve().parents[2] / "reports" / "figures"


def on_files(files: Files, config: Any) -> Files:
    """Add every figure of ``reports/figures/`` to the site's files as ``figures/NAME``."""
    for png in sorted(FIGURES.glob("*.png")):
        files.append(File.generated(config, f"figures/{png.name}", abs_src_path=str(png)))
    return files


def _role_code(m: re.Match[str]) -> str:
    name = m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2)
    return f"<code>{name}</code>"


def on_page_content(html: str, **kwargs: Any) -> str:
    """The page's HTML with the docstrings' Sphinx roles replaced by the code they name."""
    return _ROLE.sub(_role_code, html)
