"""The typed vehicle: one frozen dataclass per schema section, whose fields are exactly the schema's keys.

SCHEMA stays the one list of keys; these tests hold the dataclasses to it (names, order and the
Python type that each key's kind validates to), and show with mypy itself that a misspelt key is a
type error rather than a failure at render time.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import typing
from pathlib import Path
from typing import Any, Literal

import pytest

from gen.config import SCHEMA, SECTION_TYPES, Axis, Key, Vehicle, load_vehicle

REPO = Path(__file__).resolve().parents[2]


def _python_type(key: Key) -> Any:
    """The type a value of this kind has once validated (see the kinds in gen/config/schema.py)."""
    simple: dict[str, Any] = {"float": float, "int": int, "str": str, "axis": Axis,
                              "floats": tuple[float, ...], "float?": float | None,
                              "float*": float}  # absent: derived from the other keys when the vehicle is built
    if key.kind == "choice":
        return Literal[key.choices]  # type: ignore[valid-type]
    return simple[key.kind]


def test_every_section_has_its_dataclass() -> None:
    assert set(SECTION_TYPES) | {"vehicle"} == set(SCHEMA)
    hints = typing.get_type_hints(Vehicle)
    for section, cls in SECTION_TYPES.items():
        assert dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen, section  # type: ignore[attr-defined]
        assert hints[section] is cls, section


@pytest.mark.parametrize("section", sorted(SECTION_TYPES))
def test_fields_are_the_schema_keys(section: str) -> None:
    cls = SECTION_TYPES[section]
    names = [f.name for f in dataclasses.fields(cls)]
    assert names == list(SCHEMA[section]), f"[{section}] dataclass fields differ from SCHEMA's keys"
    hints = typing.get_type_hints(cls)
    for name, key in SCHEMA[section].items():
        assert hints[name] == _python_type(key), f"{section}.{name}: {hints[name]} for kind {key.kind!r}"


def test_vehicle_section_keys_are_vehicle_fields() -> None:
    hints = typing.get_type_hints(Vehicle)
    for name, key in SCHEMA["vehicle"].items():
        assert hints[name] == _python_type(key), name


def test_loaded_values_have_the_declared_types() -> None:
    """The reference vehicle, loaded: each value is an instance of its field's type (floats as floats,
    lists as tuples, choices among the schema's choices)."""
    veh = load_vehicle(None)
    for section, cls in SECTION_TYPES.items():
        obj = getattr(veh, section)
        assert isinstance(obj, cls)
        for name, key in SCHEMA[section].items():
            value = getattr(obj, name)
            if key.kind == "floats":
                assert isinstance(value, tuple) and all(type(x) is float for x in value), f"{section}.{name}"
            elif key.kind == "choice":
                assert value in key.choices and type(value) is type(key.choices[0]), f"{section}.{name}"
            elif key.kind == "float*":
                assert type(value) is float, f"{section}.{name}"
            elif key.kind == "float?":
                assert value is None or type(value) is float, f"{section}.{name}"
            elif key.kind == "float":
                assert type(value) is float, f"{section}.{name}"
    with pytest.raises(dataclasses.FrozenInstanceError):
        veh.controller.period = 1.0  # type: ignore[misc]


@pytest.mark.slow
def test_a_misspelt_key_is_a_type_error(tmp_path: Path) -> None:
    """mypy --strict rejects an attribute that is not a schema key and accepts the right one."""
    good = tmp_path / "good.py"
    bad = tmp_path / "bad.py"
    body = "from gen.config import load_vehicle\n\nveh = load_vehicle(None)\nperiod: float = veh.controller.{}\n"
    good.write_text(body.format("period"))
    bad.write_text(body.format("perod"))
    cmd = [sys.executable, "-m", "mypy", "--strict", "--no-incremental", "--follow-imports=silent"]
    res = subprocess.run([*cmd, str(good), str(bad)], cwd=REPO, capture_output=True, text=True, check=False)
    errors = [line for line in res.stdout.splitlines() if ": error:" in line]
    assert res.returncode == 1 and len(errors) == 1, res.stdout  # one run, both files: only the misspelling
    assert errors[0].startswith(str(bad)) and '"Controller" has no attribute "perod"' in errors[0], res.stdout
