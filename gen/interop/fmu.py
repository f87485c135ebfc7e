"""The generated controller as an FMI 2.0 co-simulation FMU (``clutchgen fmu``).

Everything is derived from the firmware's interface.json: one FMU variable per
interface input (causality input) and output (causality output), both of
variability discrete. A signal whose raw value *is* its physical value (lsb 1,
offset 0: the phase, a frame counter) is an Integer; every other one a Real in
physical units with its unit definition, min, max and description. The wrapper
C (``templates/fmu/fmu_clutch.c.j2``) converts exactly as interface.json states
(its header comment is the one statement of the rule) and accepts only the
controller period as communication step.

The archive is a source FMU (``sources/``: the wrapper and the controller's
sources) with a ``binaries/linux64`` shared object compiled at generation time
with the headers of the fmpy package; every zip entry has the same fixed
timestamp, so the same firmware gives the same bytes.
"""

from __future__ import annotations

import hashlib
import io
import json
import subprocess
import tempfile
import zipfile
from importlib import resources
from pathlib import Path
from typing import Any

from gen.codegen.render import environment
from gen.codegen.toolchain import STRICT_FLAGS

#: The FMU's modelIdentifier: the shared object's and the zip's base name.
MODEL_IDENTIFIER = "clutch_ctrl"
#: The wrapper source's name inside ``sources/``.
WRAPPER = "fmu_clutch.c"
#: Relative tolerance on the communication step size and point [1] (5 ns at a 5 ms period).
STEP_TOL = 1e-6
#: Timestamp of every zip entry (the earliest a zip can store), for byte-identical archives.
ZIP_TIME = (1980, 1, 1, 0, 0, 0)
#: SI base-unit exponents of the units interface.json uses (FMI 2.0 BaseUnit attributes).
BASE_UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "rad/s": {"rad": 1, "s": -1},
    "N m": {"kg": 1, "m": 2, "s": -2},
    "s": {"s": 1},
}
#: Extra flags of the FMU binary: position-independent, only the fmi2 API exported, no FMA
#: contraction (the conversions must round as the cffi build's numpy ones do), no build id.
SO_FLAGS = ["-fPIC", "-fvisibility=hidden", "-ffp-contract=off"]


def fmi_headers_dir() -> Path:
    """The folder of the FMI 2.0 headers shipped by fmpy (fmi2Functions.h and its includes)."""
    path = Path(str(resources.files("fmpy"))) / "c-code"
    if not (path / "fmi2Functions.h").is_file():
        raise RuntimeError(f"fmpy ships no fmi2Functions.h in {path}")
    return path


def is_integer_signal(sig: dict[str, Any]) -> bool:
    """True for a signal whose raw value is its physical value (lsb 1, offset 0): an FMI Integer."""
    return float(sig["lsb"]) == 1.0 and float(sig["offset"]) == 0.0


def _c_double(x: float) -> str:
    """A C double literal that parses to exactly ``x``."""
    text = repr(float(x))
    return text if any(ch in text for ch in ".en") else text + ".0"


def _start_raw(sig: dict[str, Any]) -> int:
    """The raw start value: 0 saturated into the raw range."""
    return min(max(0, int(sig["raw_min"])), int(sig["raw_max"]))


def variables(interface: dict[str, Any]) -> list[dict[str, Any]]:
    """Every FMU variable in modelDescription order (inputs, then outputs), value reference = position."""
    out: list[dict[str, Any]] = []
    for causality, key, member in (("input", "inputs", "in"), ("output", "outputs", "out")):
        for sig in interface[key]:
            lsb, offset = float(sig["lsb"]), float(sig["offset"])
            start = _start_raw(sig)
            integer = is_integer_signal(sig)
            if not integer and sig["unit"] not in BASE_UNITS:
                raise ValueError(f"interface signal {sig['name']}: unit {sig['unit']!r} has no SI definition "
                                 f"(known: {', '.join(BASE_UNITS)})")
            out.append({
                **sig, "vr": len(out), "index": len(out) + 1, "causality": causality,
                "type": "Integer" if integer else "Real", "member": f"{member}.{sig['name']}",
                "description": f"{sig['doc']} [{sig['unit'] or '-'}]; {sig['ctype']} raw, lsb {lsb:g}",
                "lsb_c": _c_double(lsb), "offset_c": _c_double(offset), "start_raw": start,
                "min_x": repr(float(sig["raw_min"]) * lsb + offset),
                "max_x": repr(float(sig["raw_max"]) * lsb + offset),
                "start_x": repr(start * lsb + offset),
            })
    return out


def guid(firmware: dict[str, bytes]) -> str:
    """A GUID from the SHA-256 of the firmware's files, so that the same firmware gives the same FMU."""
    h = hashlib.sha256()
    for name in sorted(firmware):
        h.update(name.encode() + b"\0" + hashlib.sha256(firmware[name]).digest())
    d = h.hexdigest()
    return "{" + f"{d[:8]}-{d[8:12]}-{d[12:16]}-{d[16:20]}-{d[20:32]}" + "}"


def render(firmware: dict[str, bytes]) -> dict[str, bytes]:
    """The wrapper source and modelDescription.xml of a firmware ({name: bytes})."""
    interface = json.loads(firmware["interface.json"])
    sources = sorted(n for n in firmware if n.endswith((".c", ".h")))
    var = variables(interface)
    used = sorted({v["unit"] for v in var if v["type"] == "Real"})
    ctx = {
        "guid": guid(firmware), "vehicle": interface["vehicle"], "generator": interface["generator"],
        "period_s": repr(float(interface["period_s"])), "step_tol": repr(STEP_TOL), "variables": var,
        "inputs": [v for v in var if v["causality"] == "input"],
        "outputs": [v for v in var if v["causality"] == "output"],
        "model_identifier": MODEL_IDENTIFIER,
        "source_files": sorted([WRAPPER, *(n for n in sources if n.endswith(".c"))]),
        "units": [{"name": u, "base": sorted(BASE_UNITS[u].items())} for u in used],
    }
    env = environment()
    return {
        WRAPPER: env.get_template(f"fmu/{WRAPPER}.j2").render(**ctx).encode(),
        "modelDescription.xml": env.get_template("fmu/modelDescription.xml.j2").render(**ctx).encode(),
    }


def compile_binary(sources: dict[str, bytes], cc: str = "gcc") -> bytes:
    """The linux64 shared object of the wrapper and the controller, built in a scratch folder.

    Compiled with the firmware's strict flags (warnings are errors) from relative file names
    in one folder, linked without a build id: the same sources give the same bytes.
    """
    with tempfile.TemporaryDirectory(prefix="clutchgen-fmu-") as tmp:
        work = Path(tmp)
        for name, data in sources.items():
            (work / name).write_bytes(data)
        c_files = sorted(n for n in sources if n.endswith(".c"))
        so = f"{MODEL_IDENTIFIER}.so"
        cmd = [cc, *STRICT_FLAGS, *SO_FLAGS, "-I", ".", "-I", str(fmi_headers_dir()), "-shared",
               "-Wl,--build-id=none", "-o", so, *c_files, "-lm"]
        res = subprocess.run(cmd, cwd=work, capture_output=True, text=True, check=False)
        if res.returncode != 0:
            raise RuntimeError(f"{cc} failed on the FMU sources:\n{res.stderr}")
        return (work / so).read_bytes()


def zip_bytes(files: dict[str, bytes]) -> bytes:
    """A deflated zip of ``files`` in name order, every entry with :data:`ZIP_TIME` and mode 0644."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name in sorted(files):
            info = zipfile.ZipInfo(name, date_time=ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o100755 if name.endswith(".so") else 0o100644) << 16
            info.create_system = 3
            zf.writestr(info, files[name], compresslevel=9)
    return buf.getvalue()


def build_fmu(firmware: dict[str, bytes]) -> bytes:
    """The FMU archive of a generated firmware package ({file name: bytes}, as ``clutchgen firmware`` writes)."""
    rendered = render(firmware)
    sources = {n: b for n, b in firmware.items() if n.endswith((".c", ".h"))}
    sources[WRAPPER] = rendered[WRAPPER]
    binary = compile_binary(sources)
    files = {f"sources/{n}": b for n, b in sources.items()}
    files["modelDescription.xml"] = rendered["modelDescription.xml"]
    files[f"binaries/linux64/{MODEL_IDENTIFIER}.so"] = binary
    files["resources/interface.json"] = firmware["interface.json"]
    return zip_bytes(files)
