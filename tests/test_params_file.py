"""Parameter files (`NonlinearParams.save/load`, `PlantParams.save/load`): bit for bit, None kept, errors."""

import json
import math

import numpy as np
import pytest

from pneumatic_gym import NonlinearParams, PlantParams
from pneumatic_gym.params_file import params_class_name


def test_nonlinear_round_trip_is_bit_for_bit(tmp_path):
    rng = np.random.default_rng(3)
    # values with full 53-bit mantissas, which a decimal printing that loses digits would not keep
    p = NonlinearParams(mass=1.0 + rng.random(), static_friction=9.0 * (1 + 1e-3 * rng.random()),
                        coulomb_friction=6.3 + rng.random() * 1e-7,
                        sonic_conductance=3.9e-9 * (1 + rng.random()),
                        dead_volume_p=8.0e-6 + 1e-12 * rng.random())  # fmt: skip
    p.save(tmp_path / "p.json")
    q = NonlinearParams.load(tmp_path / "p.json")
    assert q == p
    for name in ("mass", "static_friction", "coulomb_friction", "sonic_conductance", "dead_volume_p"):
        assert getattr(q, name).hex() == getattr(p, name).hex()
    assert q.null_pressure is None
    doc = json.loads((tmp_path / "p.json").read_text())
    assert doc["format"] == "pneumatic-gym.NonlinearParams" and doc["version"] == 1
    assert doc["params"]["null_pressure"] is None
    assert params_class_name(tmp_path / "p.json") == "NonlinearParams"


def test_null_pressure_value_kept_and_partial_file_takes_defaults(tmp_path):
    p = NonlinearParams(null_pressure=3.3e5)
    p.save(tmp_path / "a.json")
    assert NonlinearParams.load(tmp_path / "a.json").null_pressure == 3.3e5
    (tmp_path / "b.json").write_text(json.dumps(
        {"format": "pneumatic-gym.NonlinearParams", "version": 1, "params": {"mass": 1.5}}))
    assert NonlinearParams.load(tmp_path / "b.json") == NonlinearParams(mass=1.5)


def test_plant_params_round_trip(tmp_path):
    p = PlantParams(valve_gain=1.17e-4 * math.pi / 3, damping=27.123456789)
    p.save(tmp_path / "lin.json")
    assert PlantParams.load(tmp_path / "lin.json") == p
    assert params_class_name(tmp_path / "lin.json") == "PlantParams"


def test_bad_files_name_what_is_wrong(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.json"):
        NonlinearParams.load(tmp_path / "missing.json")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        NonlinearParams.load(tmp_path / "x.json")
    PlantParams().save(tmp_path / "lin.json")
    with pytest.raises(ValueError, match="PlantParams"):
        NonlinearParams.load(tmp_path / "lin.json")
    (tmp_path / "v.json").write_text(json.dumps({"format": "pneumatic-gym.NonlinearParams", "version": 2,
                                                 "params": {}}))
    with pytest.raises(ValueError, match="version"):
        NonlinearParams.load(tmp_path / "v.json")
    (tmp_path / "u.json").write_text(json.dumps({"format": "pneumatic-gym.NonlinearParams", "version": 1,
                                                 "params": {"mas": 1.0}}))
    with pytest.raises(ValueError, match="unknown field.*mas"):
        NonlinearParams.load(tmp_path / "u.json")
    (tmp_path / "n.json").write_text(json.dumps({"format": "pneumatic-gym.NonlinearParams", "version": 1,
                                                 "params": {"mass": -1.0}}))
    with pytest.raises(ValueError, match="n.json.*NonlinearParams.mass"):
        NonlinearParams.load(tmp_path / "n.json")


def test_calibration_result_document_is_read(tmp_path):
    p = NonlinearParams(static_friction=8.0)
    doc = {"format": "pneumatic-gym.CalibrationResult", "version": 1,
           "params_format": "pneumatic-gym.NonlinearParams",
           "params": {"static_friction": 8.0}, "fit_percent": [{"position": 98.0}]}
    (tmp_path / "c.json").write_text(json.dumps(doc))
    assert NonlinearParams.load(tmp_path / "c.json") == p
