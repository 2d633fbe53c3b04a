"""The README's commands are what CI runs, and they are what the project offers."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def readme_commands() -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    return [line.strip() for block in blocks for line in block.splitlines() if line.strip()]


def test_ci_runs_the_readme_install_and_test_commands_verbatim() -> None:
    commands = readme_commands()
    install = next(c for c in commands if c.startswith("pip install"))
    test = next(c for c in commands if "pytest" in c)
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert install in ci and test in ci


def test_readme_main_job_module_exists() -> None:
    from pneumatic_gym.studies.cli import available_subcommands

    for command in readme_commands():
        match = re.match(r"python -m benchmarks\.(\w+)", command)
        if match:  # a checkout's entry point: benchmarks/<name>/__main__.py
            assert (ROOT / "benchmarks" / match.group(1) / "__main__.py").exists(), command
        match = re.match(r"pneumatic-gym ([a-z-]+)", command)
        if match:  # the console script's subcommand
            assert match.group(1) in available_subcommands(), command
