"""docs/design.md against the code: every section a docstring cites exists, every module path
of the module map exists, and no code points at the proof fragments folded into design.md."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DESIGN = ROOT / "docs" / "design.md"
PACKAGES = ("synth", "mpc", "scenarios", "scripts")


# A citation: "docs/design.md" then optionally "," / ":" / "(" and "section(s)", then a quote.
_CITE = re.compile(r"docs/design\.md[,:]?\s*\(?\s*(?:sections?\s+)?(?=['\"])")
_SEP = re.compile(r"\s*(?:,\s*and\s+|,\s*|\s+and\s+)(?=['\"])")
_PATH = re.compile(r"`((?:synth|mpc|scenarios|scripts)/[\w/]*?(?:\.py|/))`")


def _headings(text: str) -> list[str]:
    return [m.group(1).strip() for m in re.finditer(r"^#+ (.+)$", text, flags=re.M)]


def _sources() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def _flat(path: Path) -> str:
    """The file's text with each run of whitespace and docstring/comment line starts (``#``)
    collapsed to one space, so a citation wrapped over lines reads as one line."""
    text = re.sub(r"\n\s*#\s?", "\n", path.read_text(encoding="utf-8"))
    return re.sub(r"\s+", " ", text)


def _match_heading(text: str, pos: int, headings: list[str]) -> tuple[str, int] | None:
    """The longest heading quoted at ``text[pos]`` (closing quote the opening one; a heading
    may hold the other quote or an apostrophe), and the position after the closing quote."""
    quote = text[pos]
    for h in sorted(headings, key=len, reverse=True):
        end = pos + 1 + len(h)
        if text.startswith(h, pos + 1) and text[end:end + 1] == quote:
            return h, end + 1
    return None


def _citations(text: str, headings: list[str]) -> tuple[list[str], list[str]]:
    """(headings cited, the text of each citation that names no heading)."""
    found, bad = [], []
    for m in _CITE.finditer(text):
        pos = m.end()
        while True:
            hit = _match_heading(text, pos, headings)
            if hit is None:
                bad.append(text[pos:pos + 80])
                break
            found.append(hit[0])
            sep = _SEP.match(text, hit[1])
            if sep is None:
                break
            pos = sep.end()
    return found, bad


def _module_map(text: str) -> str:
    start = text.index("\n## Module map\n")
    end = text.index("\n## ", start + 1)
    return text[start:end]


def test_design_has_the_sections_the_docs_layout_needs():
    heads = _headings(DESIGN.read_text(encoding="utf-8"))
    for h in ("Layers", "Data flow", "Module map", "Where the paper lives", "Reading the paper",
              "Proofs: synthesis"):
        assert h in heads, h
    assert len(heads) == len(set(heads)), "duplicate headings make section references ambiguous"


def test_parser_reads_the_citation_forms_used():
    heads = ["A b", "A b of c", "Theta's set", "Module map"]
    text = ("x (proof: docs/design.md, section 'A b of c') y docs/design.md, sections 'A b' "
            "and 'Theta's set' z docs/design.md, \"Module map\" docs/design.md, section 'Nope'")
    found, bad = _citations(text, heads)
    assert found == ["A b of c", "A b", "Theta's set", "Module map"]
    assert bad == ["'Nope'"]


@pytest.mark.parametrize("path", _sources(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_cited_section_exists(path):
    heads = _headings(DESIGN.read_text(encoding="utf-8"))
    _, bad = _citations(_flat(path), heads)
    assert not bad, f"{path.relative_to(ROOT)} cites sections docs/design.md lacks: {bad}"


def test_citations_are_found_at_all():
    heads = _headings(DESIGN.read_text(encoding="utf-8"))
    cited = {h for p in _sources() for h in _citations(_flat(p), heads)[0]}
    assert {"Recursive feasibility", "The band invariant", "Optimal eps-CEGIS"} <= cited


def test_every_module_map_path_exists():
    paths = set(_PATH.findall(_module_map(DESIGN.read_text(encoding="utf-8"))))
    assert len(paths) > 50, "the module map names the modules"
    missing = sorted(p for p in paths if not (ROOT / p).exists())
    assert not missing, f"docs/design.md's module map names paths that do not exist: {missing}"


def test_every_module_is_in_the_module_map():
    text = _module_map(DESIGN.read_text(encoding="utf-8"))
    named = set(_PATH.findall(text))
    dirs = {p for p in named if p.endswith("/")}
    absent = [str(p.relative_to(ROOT)) for p in _sources()
              if str(p.relative_to(ROOT)) not in named
              and not any(str(p.relative_to(ROOT)).startswith(d) for d in dirs)]
    assert not absent, f"modules missing from docs/design.md's module map: {absent}"


def test_no_code_points_at_the_fragments():
    hits = [str(p.relative_to(ROOT)) for p in _sources()
            if "docs/fragments" in p.read_text(encoding="utf-8")]
    assert not hits, f"docs/fragments/ was folded into docs/design.md; still cited in {hits}"
