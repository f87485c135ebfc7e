"""The integer twin's state: one dataclass per struct of :mod:`gen.codegen.layout`, and its flattening.

Their fields are the layout's, in order: :func:`flatten` lists every integer in the C struct's
memory order (nested structs and arrays expanded), :func:`unflatten` inverts it and
:func:`from_c` reads a C struct (a cffi cdata) by the layout's names.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

from gen.codegen import layout
from gen.codegen.layout import Phase
from gen.twins.friction_twin import Friction


@dataclass
class Cell:
    """Twin of clutch_cell_t."""

    ie: int = 0
    ic: int = 0
    we: int = 0
    wc: int = 0
    dg: int = 0
    gcf: int = 0


@dataclass
class Observer:
    """Twin of clutch_observer_t."""

    omega_hat: int = 0
    gamma_c_hat: int = 0


@dataclass
class Delay:
    """Twin of clutch_delay_t."""

    line: list[int] = field(default_factory=list)
    head: int = 0


@dataclass
class Ctrl:
    """Twin of clutch_ctrl_t."""

    obs: Observer = field(default_factory=Observer)
    delay: Delay = field(default_factory=Delay)
    cell: Cell = field(default_factory=Cell)
    clutch_cmd: int = 0
    engine_cmd: int = 0
    gamma_e0: int = 0
    k_corr: int = 0
    slip_ref: int = 0
    y1_last: int = 0
    k: int = 0
    phase: int = Phase.IDLE
    can_counter: int = 0
    can_speed: int = 0
    can_torque: int = 0
    torque_last: int = 0
    can_age: int = 0
    can_lost: int = 0
    fric: Friction = field(default_factory=Friction)
    gearbox: list[int] = field(default_factory=list)
    fric_value: int = 0
    gentle_k: int = 0
    strategy: int = 0
    gentle: int = 0
    gearbox_head: int = 0
    gearbox_n: int = 0


#: The twin dataclass of each struct of :mod:`gen.codegen.layout` (their fields are the layout's, in order).
TWIN_OF: dict[str, type[Any]] = {layout.CELL.name: Cell, layout.OBSERVER.name: Observer,
                                 layout.DELAY.name: Delay, layout.FRICTION.name: Friction, layout.CTRL.name: Ctrl}
_LAYOUT_OF = {cls: layout.BY_NAME[name] for name, cls in TWIN_OF.items()}
T = TypeVar("T")


def flatten(obj: Any) -> list[int]:
    """Every integer of a twin struct in the C struct's declaration order (nested structs, arrays expanded)."""
    out: list[int] = []
    for f in _LAYOUT_OF[type(obj)].fields:
        v = getattr(obj, f.name)
        if f.ctype in TWIN_OF:
            out += flatten(v)
        elif f.length is not None:
            out += [int(x) for x in v]
        else:
            out.append(int(v))
    return out


def unflatten(cls: type[T], values: Sequence[int], lengths: Mapping[str, int]) -> T:
    """The twin struct of class cls from :func:`flatten`'s list; each array holds lengths[its length macro]
    values (:func:`gen.codegen.toolchain.array_lengths`)."""
    obj, rest = _take(cls, list(values), lengths)
    if rest:
        raise ValueError(f"{len(rest)} values left over after a {cls.__name__}")
    return obj  # type: ignore[no-any-return]


def _take(cls: type[Any], vals: list[int], lengths: Mapping[str, int]) -> tuple[Any, list[int]]:
    kw: dict[str, Any] = {}
    for f in _LAYOUT_OF[cls].fields:
        if f.ctype in TWIN_OF:
            kw[f.name], vals = _take(TWIN_OF[f.ctype], vals, lengths)
        elif f.length is not None:
            n = lengths[f.length]
            kw[f.name], vals = list(vals[:n]), vals[n:]
        else:
            if not vals:
                raise ValueError(f"too few values for {cls.__name__}.{f.name}")
            kw[f.name], vals = vals[0], vals[1:]
    return cls(**kw), vals


def from_c(struct: layout.Struct, c: Any) -> Any:
    """The twin of a C struct of the layout's struct: c is any object with its members as attributes
    (a cffi cdata), read by the layout's names."""
    kw: dict[str, Any] = {}
    for f in struct.fields:
        v = getattr(c, f.name)
        if f.ctype in layout.BY_NAME:
            kw[f.name] = from_c(layout.BY_NAME[f.ctype], v)
        else:
            kw[f.name] = [int(x) for x in v] if f.length is not None else int(v)
    return TWIN_OF[struct.name](**kw)
