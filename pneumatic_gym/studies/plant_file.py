"""``--plant-params FILE``: a user's own cylinder (a parameter file) for the studies' commands.

``benchmarks.score``, ``benchmarks.tune``, ``benchmarks.train_rl`` and ``benchmarks.reproduce_paper``
take ``--plant-params FILE``: a parameter file (`NonlinearParams.save`, `PlantParams.save`, or a
calibration result, `pneumatic_gym.params_file`) that replaces the package's default parameters of the
plant the command runs on. ``--params`` keeps its meaning (the controllers' parameters).

How the file relates to ``--plant``:

* a `NonlinearParams` file is for the nonlinear plant (``PneumaticPositionNonlinear-v0``) and implies
  ``--plant nonlinear`` when ``--plant`` is not given;
* a `PlantParams` file is for the linear plant (``PneumaticPosition-v0``), the default ``--plant``;
* a file given with the other ``--plant`` is an error that says which plant the file is for.

The file is read once, by the command: what travels to every job (in-process, process pool, Ray, the
training runs of ``train_rl --seeds``) is its content (`PlantFile.document`), never its path. Records
(``plant_params_file``, ``plant_params_sha256``), provenance and a training run's ``meta.json`` (both
under ``plant_params_file``: name, hash, class, every field) carry its name and content hash
(`PlantFile.sha256`: `pneumatic_gym.params_file.params_sha256`, the sha256 of the canonical JSON of
the parameters, so the same parameters hash alike whatever the file's layout). The model-based
controllers (oracle, MPC) take their model from the file's plant: on the nonlinear plant its
`NonlinearParams.linear_equivalent`.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pneumatic_gym import NonlinearParams, PlantParams
from pneumatic_gym.params_file import (
    params_class_name,
    params_document,
    params_from_document,
    params_sha256,
)

__all__ = [
    "PLANT_OF_CLASS",
    "PlantFile",
    "add_plant_params_argument",
    "check_tuned_for",
    "job_plant_params",
    "plant_file_from_document",
    "read_plant_file",
    "resolve_plant_params",
]

PLANT_OF_CLASS: dict[str, str] = {"PlantParams": "linear", "NonlinearParams": "nonlinear"}
"""The plant (``--plant``) a parameter file's class is for."""

_CLASSES: dict[str, type] = {"PlantParams": PlantParams, "NonlinearParams": NonlinearParams}


@dataclass(frozen=True)
class PlantFile:
    """A plant parameter file as the commands carry it: its name and the parameters it holds.

    Attributes
    ----------
    name : str
        The file's name (no folders: records must not hold paths of the machine that ran them).
    params : PlantParams or NonlinearParams
        The parameters (a file's missing fields take their defaults).
    """

    name: str
    params: PlantParams | NonlinearParams

    @property
    def plant(self) -> str:
        """``"linear"`` or ``"nonlinear"``: the plant these parameters are for."""
        return PLANT_OF_CLASS[type(self.params).__name__]

    @property
    def sha256(self) -> str:
        """The content hash (`pneumatic_gym.params_file.params_sha256`)."""
        return params_sha256(self.params)

    def document(self) -> dict[str, Any]:
        """The plain-JSON form a job carries: ``{"name", "sha256", "params": <params_document>}``."""
        return {"name": self.name, "sha256": self.sha256, "params": params_document(self.params)}

    def describe(self) -> dict[str, Any]:
        """What provenance and ``meta.json`` record: name, hash, class and every field's value."""
        doc = params_document(self.params)
        return {"name": self.name, "sha256": self.sha256, "class": type(self.params).__name__,
                "params": doc["params"]}  # fmt: skip

    def record_fields(self) -> dict[str, str]:
        """The keys every result record gets: ``plant_params_file`` (the name), ``plant_params_sha256``."""
        return {"plant_params_file": self.name, "plant_params_sha256": self.sha256}


def read_plant_file(path: str | Path) -> PlantFile:
    """Read a parameter file of either plant (`PlantParams` or `NonlinearParams`, or a calibration result).

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        Naming the file: not a parameter file, of another class, a bad field.
    """
    cls_name = params_class_name(path)
    if cls_name not in _CLASSES:
        raise ValueError(f"parameter file {str(path)!r} holds {cls_name}, not PlantParams or NonlinearParams")
    doc = json.loads(Path(path).read_text())
    params = params_from_document(_CLASSES[cls_name], doc, f"parameter file {str(path)!r}")
    return PlantFile(Path(path).name, params)


def plant_file_from_document(doc: dict[str, Any] | None) -> PlantFile | None:
    """The `PlantFile` a job carries (`PlantFile.document`), or None for the package's default plant.

    Raises
    ------
    ValueError
        If the content does not hash to the recorded ``sha256`` (a job description altered on the way).
    """
    if doc is None:
        return None
    fmt = doc["params"].get("format", "")
    cls_name = fmt.rpartition(".")[2]
    if cls_name not in _CLASSES:
        raise ValueError(f"plant parameters {doc.get('name')!r} carried by a job hold {fmt!r}")
    source = f"plant parameters {doc['name']!r} carried by a job"
    found = PlantFile(doc["name"], params_from_document(_CLASSES[cls_name], doc["params"], source))
    if found.sha256 != doc.get("sha256"):
        raise ValueError(f"{source}: content hash {found.sha256} is not the recorded {doc.get('sha256')}")
    return found


def job_plant_params(doc: dict[str, Any] | None) -> PlantParams | NonlinearParams | None:
    """The parameters a job's ``plant_params`` argument (`PlantFile.document`) carries; None for None."""
    file = plant_file_from_document(doc)
    return None if file is None else file.params


def add_plant_params_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--plant-params FILE`` (see the module docstring); `resolve_plant_params` reads it."""
    parser.add_argument(
        "--plant-params", default=None, metavar="FILE",
        help="your cylinder: a parameter file (NonlinearParams.save, PlantParams.save or a calibration "
        "result) replacing the plant's default parameters; a NonlinearParams file is for --plant nonlinear "
        "(and implies it), a PlantParams file for the linear plant",
    )  # fmt: skip


def resolve_plant_params(args: argparse.Namespace, parser: argparse.ArgumentParser,
                         default_plant: str = "linear") -> PlantFile | None:  # fmt: skip
    """Read ``args.plant_params`` and settle ``args.plant`` (parsed with ``default=None``).

    Sets ``args.plant`` (the file's plant when ``--plant`` is not given, else ``default_plant``) and
    ``args.plant_file`` (the `PlantFile`, or None). A file that cannot be read, or given with the other
    ``--plant``, is a parser error naming the file and both plants.
    """
    file = None
    if args.plant_params is not None:
        try:
            file = read_plant_file(args.plant_params)
        except (OSError, ValueError) as exc:
            parser.error(f"--plant-params {args.plant_params}: {exc}")
        if args.plant is not None and args.plant != file.plant:
            parser.error(
                f"--plant-params {args.plant_params} holds {type(file.params).__name__}, parameters of the "
                f"{file.plant} plant, but --plant is {args.plant}: give --plant {file.plant} (or leave "
                "--plant out), or a file of the other class"
            )
        args.plant = file.plant
    elif args.plant is None:
        args.plant = default_plant
    args.plant_file = file
    return file


def check_tuned_for(params: str, plant_file: PlantFile | None) -> None:
    """A ``--params`` file written by ``benchmarks.tune --plant-params`` is for that cylinder only.

    Such a file records the cylinder it was tuned on (``plant_params_file``: name and sha256); it is
    taken only with a ``--plant-params`` file of the same content hash. ``tuned`` and ``defaults`` and
    files without that record go with any plant.

    Raises
    ------
    ValueError
        Naming both files and both hashes: a set tuned for another cylinder, or for a cylinder while
        ``--plant-params`` is not given.
    """
    if params in ("tuned", "defaults") or not Path(params).is_file():
        return  # (load_overrides reports a missing file)
    try:
        doc = json.loads(Path(params).read_text())
    except (OSError, ValueError):
        return  # load_overrides says what is wrong
    tuned_for = doc.get("plant_params_file") if isinstance(doc, dict) else None
    if not isinstance(tuned_for, dict):
        return
    want = tuned_for.get("sha256")
    if plant_file is None:
        raise ValueError(f"--params {params} was tuned on the cylinder {tuned_for.get('name')!r} (sha256 "
                         f"{want}): give that file as --plant-params")  # fmt: skip
    if plant_file.sha256 != want:
        raise ValueError(f"--params {params} was tuned on the cylinder {tuned_for.get('name')!r} (sha256 "
                         f"{want}), not on --plant-params {plant_file.name} (sha256 {plant_file.sha256})")
