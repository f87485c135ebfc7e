"""The form of the generated C: clang-format's fixed point, lines within the style's limit, each
function and each constant defined once, a banner naming the template, Doxygen on the API.

The committed firmware/ is checked as it stands, and the separable and 32-bit layouts as
generated in the session, since their templates take other branches.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path
from typing import Any

import pytest
from helpers.fwfixtures import Built, build_firmware

from gen.codegen import cformat
from gen.codegen.render import TEMPLATE_DIR

REPO = Path(__file__).resolve().parents[2]
FIRMWARE = REPO / "firmware"
C_FILES = sorted([*FIRMWARE.glob("*.c"), *FIRMWARE.glob("*.h")])
LAYOUTS = [{"table_layout": "separable"}, {"word_length": 32}]


def _column_limit() -> int:
    """ColumnLimit of the committed style file, the one source of the line length."""
    text = (REPO / ".clang-format").read_text()
    m = re.search(r"^ColumnLimit:\s*(\d+)\s*$", text, re.M)
    assert m, "the style file names no ColumnLimit"
    return int(m.group(1))


def _c_sources(files: dict[str, bytes]) -> dict[str, str]:
    return {name: data.decode() for name, data in files.items() if name.endswith((".c", ".h"))}


def _committed() -> dict[str, str]:
    return {p.name: p.read_text() for p in C_FILES}


# The variants' builds are slow (each generates and compiles a firmware); the committed sources are not.
@pytest.fixture(scope="module", params=[pytest.param({}, id="committed"),
                                        *(pytest.param(o, id=i, marks=pytest.mark.slow)
                                          for o, i in zip(LAYOUTS, ["separable", "32-bit"], strict=True))])
def sources(request: pytest.FixtureRequest, fw_root: Path) -> dict[str, str]:
    options: dict[str, Any] = request.param
    if not options:
        return _committed()
    built: Built = build_firmware(fw_root, **options)
    return _c_sources(built.fw.files)


def test_the_root_style_file_is_the_packaged_one() -> None:
    assert (REPO / ".clang-format").resolve() == cformat.STYLE_FILE.resolve()


def test_clang_format_leaves_firmware_unchanged() -> None:
    """The wheel's clang-format, run as a developer would at the repository root (the style file is
    found by its name), reports nothing to change in any committed .c or .h."""
    assert C_FILES
    res = subprocess.run([cformat.executable(), "--style=file", "--dry-run", "-Werror",
                          *[str(p.relative_to(REPO)) for p in C_FILES]],
                         cwd=REPO, capture_output=True, text=True, check=False)
    assert res.returncode == 0 and not res.stderr, res.stderr[:3000]


def test_lines_fit_the_column_limit(sources: dict[str, str]) -> None:
    limit = _column_limit()
    long = [(name, i, len(line)) for name, text in sources.items()
            for i, line in enumerate(text.splitlines(), 1) if len(line) > limit]
    assert not long, f"lines over {limit} characters: {long[:10]}"


# ----------------------------------------------------------------------------- one definition each

_KEYWORDS = frozenset("""auto break case char const continue default do double else enum extern float for goto
if inline int long register restrict return short signed sizeof static struct switch typedef union
unsigned void volatile while int8_t int16_t int32_t int64_t uint8_t uint16_t uint32_t uint64_t""".split())
_FUNCTION = re.compile(r"^(?:static\s+)?(?:inline\s+)?[A-Za-z_][\w\s\*]*?\b(\w+)\s*\(([^;{]*?)\)\s*\n\{\n(.*?)\n\}",
                       re.M | re.S)


def _shape(params: str, body: str) -> str:
    """The function with every identifier renamed in order of appearance (keywords and types kept):
    two functions of the same shape differ only in names, i.e. one is a copy of the other."""
    names: dict[str, str] = {}

    def rename(m: re.Match[str]) -> str:
        word = m.group(0)
        if word in _KEYWORDS:
            return word
        return names.setdefault(word, f"v{len(names)}")

    return re.sub(r"\b[A-Za-z_]\w*\b", rename, " ".join(f"{params} {body}".split()))


def _functions(text: str) -> list[tuple[str, str]]:
    return [(m.group(1), _shape(m.group(2), m.group(3))) for m in _FUNCTION.finditer(text)]


def test_no_function_is_defined_twice(sources: dict[str, str]) -> None:
    """No name defined twice, and no two functions that are copies of each other under renaming."""
    seen: dict[str, str] = {}
    shapes: dict[str, str] = {}
    for name, text in sources.items():
        fns = _functions(text)
        # Every brace at column 0 opens a function body: the pattern found each one.
        assert len(fns) == text.count("\n{\n"), f"{name}: {len(fns)} functions matched, pattern stale"
        for fn, shape in fns:
            assert fn not in seen, f"{fn} defined in {seen.get(fn)} and {name}"
            seen[fn] = name
            assert shape not in shapes, f"{name}: {fn} is a renamed copy of {shapes[shape]}"
            shapes[shape] = fn


def test_the_copy_check_is_live() -> None:
    """Two trilinear functions that differ only in the sample function they call (as
    clutch_interp.c had them) are found to be copies; two that compute differently are not."""
    tri = "static int32_t {0}(uint16_t ie, int32_t w)\n{{\n    return cf_lerp({1}(ie), {1}(ie + 1U), w);\n}}\n"
    text = tri.format("a_tri", "a_at") + "\n" + tri.format("b_tri", "b_at")
    (_, first), (_, second) = _functions(text)
    assert first == second
    other = text.replace("ie + 1U), w)", "ie + 2U), w)", 1)
    (_, first), (_, second) = _functions(other)
    assert first != second


def test_each_constant_is_defined_once(sources: dict[str, str]) -> None:
    where: dict[str, list[str]] = {}
    for name, text in sources.items():
        for macro in re.findall(r"^#define\s+(\w+)", text, re.M):
            where.setdefault(macro, []).append(name)
    twice = {m: files for m, files in where.items() if len(files) > 1}
    assert not twice, twice


def test_a_ratio_prints_no_unit(sources: dict[str, str]) -> None:
    """A dimensionless gain reads '= 0.77 as c / 2^s', never '= 0.77 1 as c / 2^s'."""
    bad = [(name, m.group(0)) for name, text in sources.items()
           for m in re.finditer(r"[\d.e+-]+ 1 as c / 2\^s", text)]
    assert not bad, bad
    assert any(" as c / 2^s" in text for text in sources.values())


# ----------------------------------------------------------------------------- banner and Doxygen


def test_every_generated_file_names_its_template() -> None:
    """Each file rendered from a template says which one in its first lines; that template exists."""
    templated = [*C_FILES, FIRMWARE / "clutch.a2l", FIRMWARE / "README.md", FIRMWARE / "DEVIATIONS.md"]
    for path in templated:
        head = "\n".join(path.read_text().splitlines()[:3])
        m = re.search(r"from the template (\S+?\.j2)\b", head)
        assert m, f"{path.name}: no banner naming its template"
        assert m.group(1).endswith(f"/{path.name}.j2"), (path.name, m.group(1))
        assert (TEMPLATE_DIR / m.group(1)).is_file(), m.group(1)


_DECL = re.compile(r"(/\*\*(?:(?!\*/).)*\*/)\s*\n((?:[a-z]\w*\s+)+\**(\w+)\(([^)]*)\);)", re.S)
_PROTO = re.compile(r"^(?!static|typedef|#|\s|/|\*|\})[a-z][\w\s\*]*\b(\w+)\(([^)]*)\);", re.M)


def _params(params: str) -> list[tuple[str, str]]:
    """(type, name) of each parameter."""
    out = []
    for p in params.split(","):
        p = " ".join(p.split())
        if p and p != "void":
            m = re.match(r"(.*?)(\w+)$", p)
            assert m, p
            out.append((m.group(1).strip(), m.group(2)))
    return out


@pytest.mark.parametrize("header", [p for p in C_FILES if p.suffix == ".h"], ids=lambda p: p.name)
def test_public_api_has_doxygen(header: Path) -> None:
    """@file names the file; every function a header declares has @brief, an @param per parameter
    (a scalar with its unit in brackets or its Q format), and @return exactly when it returns."""
    text = header.read_text()
    assert re.search(rf"^ \* @file {re.escape(header.name)}$", text, re.M), header.name
    declared = {m.group(1) for m in _PROTO.finditer(text)}
    documented = {}
    for m in _DECL.finditer(text):
        doc, proto, fn, params = m.group(1), m.group(2), m.group(3), m.group(4)
        documented[fn] = True
        assert "@brief" in doc, fn
        named = re.findall(r"@param(?:\[[a-z,]+\])?\s+(\w+)\s+([^@]*)", doc)
        assert [n for n, _ in named] == [n for _, n in _params(params)], (fn, named)
        for (ctype, pname), (_, text_) in zip(_params(params), named, strict=True):
            if "*" not in ctype:
                assert re.search(r"\[[^\]]+\]|\bQ\s?\w", text_), f"{fn}({pname}): no unit or Q format"
        returns = not proto.startswith(("void ", "static inline void "))
        assert ("@return" in doc) == returns, fn
    assert declared <= set(documented), f"undocumented: {sorted(declared - set(documented))}"


def test_a_failing_clang_format_is_one_line(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """clang-format's own failure (here: a style file that is not there) is the project's ToolError,
    on one line, not a traceback or unformatted output."""
    from gen.errors import ToolError

    monkeypatch.setattr(cformat, "STYLE_FILE", tmp_path / "missing.yml")
    with pytest.raises(ToolError) as info:
        cformat.format_c("x.c", "int x;\n")
    line = info.value.line()
    assert line.startswith("clutchgen: error: ") and "x.c" in line and "\n" not in line
