"""The documentation's examples run as printed, and the site's navigation covers every page.

The README's "A short example" and every Python block of the user guide (docs/guide/*.md) run in a
fresh interpreter from a scratch folder, with the repository on ``PYTHONPATH``; a page's blocks run in
order in one script, as a reader would paste them. The guide's "Score your own controller" section
trains an SB3 model and runs the benchmark: tests/test_readme_policy.py runs it. The strict build of the
site (broken links and anchors are errors) is `.ci/run`'s ``mkdocs build --strict``; here, a cheap check
that every Markdown page under docs/ is in mkdocs.yml's nav and every nav entry exists.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SKIP_SECTIONS = {"## Score your own controller"}  # run by tests/test_readme_policy.py


def python_blocks(text: str, section: str | None = None) -> list[str]:
    """The ```python blocks of a Markdown text (of one ``## `` section when given), in order."""
    if section is not None:
        assert section in text, f"no {section!r} section"
        text = text.split(section, 1)[1].split("\n## ", 1)[0]
    else:
        parts = re.split(r"(?m)^(?=## )", text)
        text = "".join(p for p in parts if not any(p.startswith(s) for s in SKIP_SECTIONS))
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


GUIDE_PAGES = [p for p in sorted((DOCS / "guide").glob("*.md")) if python_blocks(p.read_text())]


def run_script(code: str, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    script = tmp_path / "example.py"
    script.write_text(code)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)  # fmt: skip


def test_readme_short_example_runs(tmp_path: Path) -> None:
    blocks = python_blocks((ROOT / "README.md").read_text(), "## A short example")
    assert len(blocks) == 1
    done = run_script(blocks[0], tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    assert re.fullmatch(r"IAE \d+\.\d mm s at k = \d+ N/m\n", done.stdout), done.stdout


def test_home_page_example_runs(tmp_path: Path) -> None:
    blocks = python_blocks((DOCS / "index.md").read_text())
    assert len(blocks) == 1
    done = run_script(blocks[0], tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]


@pytest.mark.parametrize("page", GUIDE_PAGES, ids=[p.stem for p in GUIDE_PAGES])
def test_guide_examples_run(page: Path, tmp_path: Path) -> None:
    code = "\n".join(python_blocks(page.read_text()))
    # what an example needs beyond the core install: skip where that extra is missing
    needs = {"stable_baselines3": ("stable_baselines3", "load_agent("), "control": ("to_control(",)}
    for module, marks in needs.items():
        if any(mark in code for mark in marks):
            pytest.importorskip(module)
    done = run_script(code, tmp_path)
    assert done.returncode == 0, f"{page.name}:\n{done.stderr[-3000:]}"


def nav_pages(nav: object) -> list[str]:
    if isinstance(nav, str):
        return [nav]
    if isinstance(nav, dict):
        return [p for v in nav.values() for p in nav_pages(v)]
    if isinstance(nav, list):
        return [p for v in nav for p in nav_pages(v)]
    return []


def test_every_page_is_in_the_nav_and_every_nav_entry_exists() -> None:
    yaml = pytest.importorskip("yaml")
    text = (ROOT / "mkdocs.yml").read_text()
    # the nav alone: the rest of the file holds a python/object tag that safe_load refuses
    nav = yaml.safe_load(text[text.index("\nnav:") :])["nav"]
    listed = nav_pages(nav)
    assert len(listed) == len(set(listed)), "a page listed twice in the nav"
    on_disk = sorted(str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md"))
    assert sorted(listed) == on_disk
