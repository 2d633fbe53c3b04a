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
import shutil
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


def mkdocs_build(config: Path, site: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    # never -q: mkdocs counts the warnings that --strict turns into errors only at the log levels it
    # shows, so a quiet strict build with a broken link exits 0 (seen with mkdocs 1.6.1)
    command = [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "-d", str(site)]
    return subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


def test_site_builds_strictly_and_a_broken_link_fails_it(tmp_path: Path) -> None:
    """`.ci/run`'s build, and the same build with one planted broken link and one broken anchor."""
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    done = mkdocs_build(ROOT / "mkdocs.yml", tmp_path / "site")
    assert done.returncode == 0, done.stderr[-3000:]
    assert (tmp_path / "site" / "api" / "envs" / "index.html").is_file()
    # a copy of the pages with a broken link, built against the same package sources
    shutil.copytree(DOCS, tmp_path / "docs", ignore=shutil.ignore_patterns("figures"))
    shutil.copytree(DOCS / "figures", tmp_path / "docs" / "figures")
    page = tmp_path / "docs" / "guide" / "vector.md"
    planted = "\nSee [a page](no-such-page.md) and [a heading](plants.md#no-such).\n"
    page.write_text(page.read_text() + planted)
    config = (ROOT / "mkdocs.yml").read_text().replace("docs_dir: docs", f"docs_dir: {tmp_path / 'docs'}")
    config = config.replace('paths: ["."]', f'paths: ["{ROOT}"]')
    assert str(tmp_path) in config and str(ROOT) in config
    (tmp_path / "mkdocs.yml").write_text(config)
    broken = mkdocs_build(tmp_path / "mkdocs.yml", tmp_path / "site2")
    assert broken.returncode != 0
    # both are warnings (a broken anchor is only "info" by mkdocs' default: mkdocs.yml's validation)
    assert re.search(r"WARNING.*'no-such-page\.md'", broken.stderr), broken.stderr[-3000:]
    assert re.search(r"WARNING.*'#no-such'", broken.stderr), broken.stderr[-3000:]


def test_readme_links_resolve() -> None:
    """The README is not a page of the site, so the strict build does not check its links: here, every
    relative link names a file of the repository, and an anchor a heading of that page (GitHub's and the
    site's slugs, mkdocs.yml's toc slugify)."""
    slugs = pytest.importorskip("pymdownx.slugs")
    slugify = slugs.slugify(case="lower")
    links = re.findall(r"\]\(([^)\s]+)\)", (ROOT / "README.md").read_text())
    relative = [link for link in links if not re.match(r"[a-z]+://", link)]
    assert relative, "the README links into the docs"
    for link in relative:
        path, _, anchor = link.partition("#")
        target = ROOT / path
        assert target.exists(), f"README links to {link}: no {path}"
        if anchor:
            headings = re.findall(r"(?m)^#+ (.+)$", target.read_text())
            assert anchor in {slugify(h, "-") for h in headings}, f"README links to {link}: no such heading"
