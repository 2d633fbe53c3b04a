"""The user guide's "Score your own controller" examples, run as printed (from a scratch folder).

The section is in docs/guide/controllers.md (the README links to it).

The fenced blocks of that section run in order: a Python block starting with ``# <file>.py`` is written
to that file, other Python blocks run as scripts, bash blocks run in bash, all with the repository on
``PYTHONPATH``. The bash blocks call the ``pneumatic-gym`` console script: where this interpreter's
environment has none (an editable install made before the script existed), a stand-in on ``PATH``
runs the script's own entry point, ``python -m pneumatic_gym.studies.cli``. One substitution keeps the
suite short: the example's ``.learn(20_000)`` trains 512
steps here (the number of training steps changes nothing the benchmark does with the model).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "guide" / "controllers.md"
SECTION = "## Score your own controller"


def section_blocks() -> list[tuple[str, str]]:
    text = PAGE.read_text()
    assert SECTION in text, f"{PAGE.relative_to(ROOT)} has no {SECTION!r} section"
    section = text.split(SECTION, 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```(python|bash)\n(.*?)```", section, flags=re.S)


def test_readme_policy_examples_run_as_printed(tmp_path):
    blocks = section_blocks()
    assert [lang for lang, _ in blocks].count("bash") == 2
    path = [str(Path(sys.executable).parent), os.environ.get("PATH", "")]
    if shutil.which("pneumatic-gym", path=os.pathsep.join(path)) is None:
        shim = tmp_path / "bin" / "pneumatic-gym"
        shim.parent.mkdir()
        shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m pneumatic_gym.studies.cli "$@"\n')
        shim.chmod(0o755)
        path.insert(0, str(shim.parent))
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PATH": os.pathsep.join(path)}
    scored: list[str] = []
    for i, (lang, code) in enumerate(blocks):
        first = code.splitlines()[0]
        if lang == "python" and re.fullmatch(r"# [\w.]+\.py", first):
            (tmp_path / first[2:]).write_text(code)
            continue
        if lang == "python":
            assert ".learn(20_000)" in code
            script = tmp_path / f"block{i}.py"
            script.write_text(code.replace(".learn(20_000)", ".learn(512)"))
            cmd = [sys.executable, str(script)]
        else:
            cmd = ["bash", "-euo", "pipefail", "-c", code]
            assert code.startswith("pneumatic-gym score "), code
            scored.append(re.search(r"--policy-name (\S+)", code).group(1))
        done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
        output = f"{done.stdout[-2000:]}\n{done.stderr[-3000:]}"
        assert done.returncode == 0, f"block {i} of {PAGE.name} failed:\n{code}\n{output}"
        if lang == "bash":
            data = json.loads((tmp_path / "results" / "results.json").read_text())
            assert data["complete"] is True
            names = {r["controller"] for r in data["records"]}
            assert names == {scored[-1], "zero", "fuzzy-pd", *(["pid"] if "pid" in code else [])}
            ours = [r for r in data["records"] if r["controller"] == scored[-1]]
            assert {r["scenario"] for r in ours} == {"paper-load-change", "random-steps"}
            assert all(r["iae"] > 0 for r in ours)
    assert scored == ["my-pd", "my-ppo"]
    assert (tmp_path / "vecnormalize.pkl").is_file()  # the statistics the SB3 example saves beside its zip
