"""The spec as built matches its TypedDict declaration (gen/codegen/spectypes.py) at every level.

mypy checks the code that reads the spec against the declaration; this test checks the other
side, the dict that build_spec really returns: the same keys at every level (no key missing,
none undeclared) and values of the declared types, and still a plain JSON document.
"""

from __future__ import annotations

import json
import types
import typing
from pathlib import Path
from typing import Any

import pytest
from helpers.fwfixtures import Built, build_firmware

from gen.codegen.spectypes import Spec


def _conforms(value: Any, tp: Any, path: str) -> None:
    """Fail with the path of the first value that does not have type ``tp``."""
    if tp is Any:
        return
    if typing.is_typeddict(tp):
        assert isinstance(value, dict), f"{path}: expected a dict for {tp.__name__}"
        hints = typing.get_type_hints(tp)
        assert set(value) == set(hints), (f"{path}: keys {sorted(set(value) ^ set(hints))} differ from "
                                          f"{tp.__name__}'s")
        for key, sub in hints.items():
            _conforms(value[key], sub, f"{path}.{key}")
        return
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is list:
        assert isinstance(value, list), f"{path}: expected a list"
        for i, item in enumerate(value):
            _conforms(item, args[0], f"{path}[{i}]")
    elif origin is dict:
        assert isinstance(value, dict), f"{path}: expected a dict"
        for key, item in value.items():
            assert isinstance(key, args[0]), f"{path}: key {key!r}"
            _conforms(item, args[1], f"{path}[{key!r}]")
    elif origin in (types.UnionType, typing.Union):
        assert any(_matches(value, a, path) for a in args), f"{path}: {value!r} is none of {args}"
    elif tp is float:
        assert isinstance(value, (int, float)) and not isinstance(value, bool), f"{path}: {value!r} is not a number"
    elif tp is int:
        assert type(value) is int, f"{path}: {value!r} ({type(value).__name__}) is not a Python int"
    elif tp is str:
        assert isinstance(value, str), f"{path}: {value!r} is not a string"
    else:
        raise AssertionError(f"{path}: no rule for {tp!r}")


def _matches(value: Any, tp: Any, path: str) -> bool:
    try:
        _conforms(value, tp, path)
    except AssertionError:
        return False
    return True


def test_default_spec_conforms(fw_default: Built) -> None:
    _conforms(fw_default.spec, Spec, "spec")
    json.dumps(fw_default.spec, allow_nan=False)


@pytest.mark.slow
@pytest.mark.parametrize("options", [{"table_layout": "separable"}, {"word_length": 32}])
def test_other_layouts_conform(fw_root: Path, options: dict[str, Any]) -> None:
    """The separable shape functions and the 32-bit tables fill the same declaration."""
    built = build_firmware(fw_root, **options)
    _conforms(built.spec, Spec, "spec")
    json.dumps(built.spec, allow_nan=False)


def test_the_check_catches_a_stray_key(fw_default: Built) -> None:
    """The walker is live: an undeclared key and a value of the wrong type are both found."""
    spec: dict[str, Any] = json.loads(json.dumps(fw_default.spec))
    spec["fmt"]["speed"]["extra"] = 1
    with pytest.raises(AssertionError, match=r"spec\.fmt\.speed: keys \['extra'\]"):
        _conforms(spec, Spec, "spec")
    spec = json.loads(json.dumps(fw_default.spec))
    spec["period_us"] = 5000.0
    with pytest.raises(AssertionError, match=r"spec\.period_us"):
        _conforms(spec, Spec, "spec")
