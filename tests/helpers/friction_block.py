"""The friction observer block (clutch_friction.c) of a compiled firmware, with its twin and its spec."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from gen.codegen.spectypes import FrictionSpec
from gen.twins.friction_twin import FrictionTwin
from helpers.fwfixtures import Built


@dataclass
class Block:
    """The firmware's cffi ffi and lib (the block's functions among them), the block's twin and spec."""

    ffi: Any
    lib: Any
    twin: FrictionTwin
    spec: FrictionSpec
    speed_frac: int
    torque_frac: int


def block_of(fw: Built) -> Block:
    """The friction block of fw, with the firmware's speed and torque formats."""
    return Block(fw.ffi, fw.lib, fw.twin.fr, fw.spec["friction"], fw.spec["fmt"]["speed"]["frac"],
                 fw.spec["fmt"]["torque"]["frac"])
