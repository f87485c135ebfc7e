"""Stage 7: render the C sources and their companions from the one description.

jinja2 is set up as CVXPYgen does (StrictUndefined, trim_blocks,
lstrip_blocks, keep_trailing_newline); every template in ``templates/`` is
named after its output (``c/clutch_interp.c.j2`` renders ``clutch_interp.c``)
and gets its own name as ``template``, which the shared ``banner`` macro of
``_macros.j2`` prints at the top of every rendered file. The rendered C then goes through
clang-format (:mod:`gen.codegen.cformat`), so its layout is the style file's.
Nothing here writes to disk: :func:`render_c` returns {file name: bytes}.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import jinja2

from gen.codegen.cformat import column_limit, format_c
from gen.codegen.fixedpoint import CTYPES
from gen.codegen.layout import BY_NAME, LAUNCH_LENGTH
from gen.codegen.spectypes import Const, Range, Spec

#: The templates: package data ``gen.templates`` (the repository's top-level ``templates/``).
TEMPLATE_DIR = Path(str(resources.files("gen.templates")))
#: C sources and headers, in build order.
C_TEMPLATES = (
    "clutch_fixed.h", "clutch_consts.h", "clutch_cal.h", "clutch_cal.c",
    "clutch_tables.h", "clutch_tables.c", "clutch_interp.h", "clutch_interp.c",
    "clutch_observer.h", "clutch_observer.c", "clutch_predictor.h", "clutch_predictor.c",
    "clutch_stab.h", "clutch_stab.c", "clutch_friction.h", "clutch_friction.c", "clutch_ctrl.h", "clutch_ctrl.c",
)


def environment() -> jinja2.Environment:
    """The jinja2 environment of every template."""
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )
    return env


class _Fmt(dict[str, Any]):
    """A format dict whose ``comment`` reads like 'int32_t Q18 [rad/s]' in templates."""

    @property
    def comment(self) -> str:
        return f"{self['ctype']} Q{self['frac']} [{self['unit']}]"

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError as exc:
            raise AttributeError(name) from exc


def _cdef(consts: dict[str, Const]) -> Callable[[str], str]:
    def cdef(name: str) -> str:
        c = consts[name]
        if c["ctype"] == "uint32_t":
            value = f"({c['value']}U)"
        else:
            value = f"(({c['ctype']}){c['value']})"
        return f"/** {c['doc']} */\n#define {name} {value}"

    return cdef


#: Most values on one line of a table initialiser.
_INIT_PER_LINE = 8


def c_init(raw: list[Any], indent: int = 0) -> str:
    """Nested C initialiser of an integer array (nested lists), one brace level per line and at
    most eight values a line at the innermost level, as many as fit the style's column limit.

    clutch_tables.c keeps this layout (clang-format is off around the tables)."""
    pad = " " * (indent + 4)
    if raw and not isinstance(raw[0], list):
        vals = [str(int(v)) for v in raw]
        width = max(len(v) for v in vals) + 2  # a value and its ", "
        per_line = max(1, min(_INIT_PER_LINE, (column_limit() - len(pad) + 1) // width))
        lines = [", ".join(vals[i:i + per_line]) for i in range(0, len(vals), per_line)]
        return "{\n" + ",\n".join(pad + line for line in lines) + "\n" + " " * indent + "}"
    inner = [c_init(sub, indent + 4) for sub in raw]
    return "{\n" + ",\n".join(pad + s for s in inner) + "\n" + " " * indent + "}"


def context(spec: Spec) -> dict[str, Any]:
    """Template variables: the spec itself, with formats and a constant helper."""
    ctx: dict[str, Any] = {**spec}
    ctx["gen"] = spec["generator"]
    f = spec["fmt"]
    ctx["fmt"] = {"speed": _Fmt(f["speed"]), "torque": _Fmt(f["torque"]), "weight": _Fmt(f["weight"]),
                  "kcorr": _Fmt(f["kcorr"]), "friction": _Fmt(f["friction"])}
    ctx["cdef"] = _cdef(spec["consts"])
    ctx["c_init"] = c_init
    ctx["t_step_cells"] = spec["design"]["t_step_cells"]
    ctx["structs"] = BY_NAME
    ctx["cal_length"] = LAUNCH_LENGTH
    ctx["friction_step_bits"] = spec["consts"]["FRIC_STEP_BITS"]["value"]
    ctx["corner_frac"] = spec["consts"]["CORNER_SHIFT"]["value"] if "CORNER_SHIFT" in spec["consts"] else None
    return ctx


def render_c(spec: Spec) -> dict[str, bytes]:
    """Every C source and header."""
    env = environment()
    ctx = context(spec)
    out: dict[str, bytes] = {}
    for name in C_TEMPLATES:
        template = f"c/{name}.j2"
        out[name] = format_c(name, env.get_template(template).render(ctx, template=template)).encode()
    return out


def render_harness(name: str, **ctx: Any) -> str:
    """A template of ``templates/harness/`` (test drivers, harness headers, cffi glue) with ctx.

    The template receives its own path as ``template``, which its banner names.
    """
    return environment().get_template(f"harness/{name}").render(ctx, template=f"harness/{name}")


#: The C functions whose intermediates each block of the range table lists.
RANGE_BLOCKS = {
    "interp": "clutch_interp.c: clutch_interp_cell, clutch_interp_y10, clutch_interp_traj",
    "observer": "clutch_observer.c: clutch_observer_step",
    "predictor": "clutch_predictor.c: clutch_predict",
    "stab": "clutch_stab.c: clutch_stab",
    "friction": "clutch_friction.c: clutch_friction_propagate, clutch_friction_sample (and the two in one, "
                "clutch_friction_propagate_sample)",
    "ctrl": "clutch_ctrl.c: clutch_ctrl_step and its phases",
}


def _headroom(row: Range) -> str:
    """Bits between the largest magnitude of a row and its limit: the type's, or 2^62 for a
    product (the domain of cf_shr_rnd)."""
    limit = 2**62 if row["name"].endswith("_product") else CTYPES[row["ctype"]][1] + 1
    big = max(abs(row["min_raw"]), abs(row["max_raw"]), 1)
    return str(max(0, (limit // big).bit_length() - 1))


def ranges_markdown(spec: Spec) -> str:
    """The value range of every intermediate, one table per block."""
    lines = ["# Value ranges of the fixed-point intermediates", "",
             "Computed by the generator from the formats; every C expression stays inside its row.",
             "physical = raw * 2^-Q. Headroom: whole bits between the largest magnitude and the limit",
             "(the type's; 2^62 for a product, the domain of the rounding shift cf_shr_rnd).",
             "The tests replay the fuzzer's corpus through the integer twin and fail if any value leaves",
             "its row; Frama-C Eva proves the C free of overflow from any state (`make prove`).", ""]
    blocks: dict[str, list[Range]] = {}
    for row in spec["ranges"]:
        blocks.setdefault(row["block"], []).append(row)
    for block, rows in blocks.items():
        lines += [f"## {block}", ""]
        if block in RANGE_BLOCKS:
            lines += [f"In {RANGE_BLOCKS[block]}.", ""]
        lines += ["| name | type | Q | raw min | raw max | min | max | unit | headroom | meaning |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['name']} | {r['ctype']} | {r['frac']} | {r['min_raw']} | {r['max_raw']} | "
                         f"{r['min']:.6g} | {r['max']:.6g} | {r['unit']} | {_headroom(r)} | {r['doc']} |")
        lines.append("")
    return "\n".join(lines)


def manifest(files: dict[str, bytes], spec: Spec) -> str:
    """SHA-256 of every generated file, the vehicle file's and the generator version."""
    doc = {
        "generator": spec["generator"],
        "vehicle": spec["vehicle"],
        "tables": spec["tables_meta"],
        "files": {name: hashlib.sha256(data).hexdigest() for name, data in sorted(files.items())},
    }
    return json.dumps(doc, indent=2) + "\n"
