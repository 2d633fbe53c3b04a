"""The ``pneumatic-gym`` command line (`pneumatic_gym.studies.cli`) and a checkout's
``python -m benchmarks.X`` entry points."""

from __future__ import annotations

import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

from pneumatic_gym.studies import cli

ROOT = Path(__file__).resolve().parents[1]

REQUIRED = {"score": "score", "reproduce": "reproduce_paper", "tune": "tune", "train": "train_rl",
            "calibrate": "calibrate", "goal": "rl_goal", "tables": "results_tables",
            "throughput": "throughput", "ray-cost": "ray_cost"}  # fmt: skip
"""The subcommands the command line must have, and the study each runs."""


def _documented_modules() -> set[str]:
    """Every ``python -m benchmarks.X`` in the README, the docs and the studies' docstrings."""
    texts = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")),
             *sorted((ROOT / "pneumatic_gym" / "studies").glob("*.py"))]  # fmt: skip
    found: set[str] = set()
    for path in texts:
        found |= set(re.findall(r"python -m benchmarks\.([a-z_]+)", path.read_text()))
    return found


def test_the_table_names_every_required_subcommand() -> None:
    for name, module in REQUIRED.items():
        assert cli.SUBCOMMANDS[name][0] == module
    for name, (_, help_) in cli.SUBCOMMANDS.items():
        assert re.fullmatch(r"[a-z][a-z-]*", name) and help_ and "\n" not in help_, name
    # every study module with a main is offered (a new study is one table entry; jobs, local_ray,
    # registry and plant_file are the studies' shared helpers)
    helpers = ("__init__", "cli", "jobs", "local_ray", "registry", "plant_file")
    studies = {p.stem for p in (ROOT / "pneumatic_gym" / "studies").glob("*.py") if p.stem not in helpers}
    assert studies <= {module for module, _ in cli.SUBCOMMANDS.values()}


def test_available_subcommands_are_the_installed_studies() -> None:
    available = cli.available_subcommands()
    for name, (module, _) in cli.SUBCOMMANDS.items():
        installed = (ROOT / "pneumatic_gym" / "studies" / f"{module}.py").is_file()
        assert (name in available) == installed, name


def test_help_lists_every_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for name, (_, help_) in cli.available_subcommands().items():
        assert re.search(rf"^  {re.escape(name)} +{re.escape(help_)}$", out, re.M), name
    assert cli.main([]) == 2  # no subcommand: the list, and a usage error


@pytest.mark.parametrize("name", sorted(cli.available_subcommands()))
def test_each_subcommand_shows_its_study_options(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        cli.main([name, "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: pneumatic-gym {name} "), out[:200]
    assert "--help" in out
    assert sys.argv[0] != f"pneumatic-gym {name}"  # restored


def test_an_unknown_or_missing_subcommand_is_a_clear_error(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["no-such-study"]) == 2
    assert "no subcommand 'no-such-study'" in capsys.readouterr().err
    monkeypatch.setitem(cli.SUBCOMMANDS, "ghost", ("no_such_study_module", "a study not installed"))
    assert "ghost" not in cli.available_subcommands()
    assert cli.main(["--help"]) == 0
    assert "ghost" not in capsys.readouterr().out
    assert cli.main(["ghost"]) == 2
    assert "its study module is not installed" in capsys.readouterr().err


def test_a_subcommand_forwards_its_arguments_and_exit_status(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = []
    study = importlib.import_module("pneumatic_gym.studies.startup")

    def fake_main(argv: list[str]) -> int:
        seen.append((list(argv), sys.argv[0]))
        return 3

    monkeypatch.setattr(study, "main", fake_main)
    assert cli.main(["startup", "--runs", "2"]) == 3
    assert seen == [(["--runs", "2"], "pneumatic-gym startup")]


def test_every_documented_python_m_benchmarks_command_has_an_entry_point() -> None:
    documented = _documented_modules()
    assert {"score", "tune", "train_rl", "reproduce_paper"} <= documented
    for module in sorted(documented):
        assert (ROOT / "benchmarks" / module / "__main__.py").is_file(), f"python -m benchmarks.{module}"
    # each entry point runs the study of the same name, which the console script offers too
    modules = {m for m, _ in cli.SUBCOMMANDS.values()}
    for main_file in sorted((ROOT / "benchmarks").glob("*/__main__.py")):
        module = main_file.parent.name
        assert module in modules
        call = f'run_study("{module}", sys.argv[1:], "python -m benchmarks.{module}")'
        assert call in main_file.read_text(), main_file


def test_python_m_benchmarks_runs_the_study_from_a_checkout() -> None:
    proc = subprocess.run([sys.executable, "-m", "benchmarks.startup", "--help"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: python -m benchmarks.startup ")
    proc = subprocess.run([sys.executable, "-m", "benchmarks.score", "--controllers", "hal9000"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 2 and "python -m benchmarks.score: error" in proc.stderr, proc.stderr


def test_score_on_a_core_install_skips_the_learned_agents(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # no SB3 (the rl extra): the learned agents are listed as skipped, the hand-written ones scored
    import importlib.util
    import json

    from pneumatic_gym.studies import score

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "stable_baselines3" else real(name, *a))  # fmt: skip
    args = score.parse_args(["--scenarios", "paper-static", "--horizon-scale", "0.01", "--no-plots",
                             "--seeds", "1", "--out", str(tmp_path)])  # fmt: skip
    args.controllers = ["pid", "ppo", "sac-nl"]
    args.named_controllers = False
    score.run(args)
    out = capsys.readouterr().out
    doc = json.loads((tmp_path / "results.json").read_text())
    assert {r["controller"] for r in doc["records"]} == {"pid"}
    for cid in ("ppo", "sac-nl"):
        assert f"note: skipping {cid}: stable_baselines3 is not installed" in out
        assert "pneumatic-gym[rl]" in doc["provenance"]["skipped_controllers"][cid]
