"""The documentation users read (README.md, docs/*.md) against the code: every parameter of
both presets in a parameter table of docs/models.md with its preset value, no pointer outside
the repository, every relative link resolving. Text only: no JAX compiles."""

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

import nonholo as nh

REPO = Path(__file__).resolve().parents[1]
MODELS = REPO / "docs" / "models.md"
USER_DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
PRESETS = {"robocar_c80": nh.robocar_c80, "pioneer_2dx": nh.pioneer_2dx}

#: Parameter tables state values to at least 6 significant digits (or exactly).
VALUE_RTOL = 1e-5

_FENCE = re.compile(r"^```.*?^```", re.M | re.S)
_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def parameter_table(text: str, preset: str) -> dict[str, str]:
    """The first table after the heading that names ``preset`` in backticks: field -> value
    cell, for rows whose first cell is a field name in backticks."""
    lines = text.splitlines()
    heading = next(
        (i for i, ln in enumerate(lines) if ln.startswith("#") and f"`{preset}`" in ln), None
    )
    assert heading is not None, f"docs/models.md has no heading naming `{preset}`"
    start = next(
        (i for i in range(heading + 1, len(lines)) if lines[i].lstrip().startswith("|")), None
    )
    assert start is not None, f"no table after the `{preset}` heading"
    header = _cells(lines[start])
    assert "field" in header and "value" in header, (
        f"the `{preset}` table needs 'field' and 'value' columns, has {header}"
    )
    i_field, i_value = header.index("field"), header.index("value")
    rows = {}
    for ln in lines[start + 2 :]:
        if not ln.lstrip().startswith("|"):
            break
        cells = _cells(ln)
        m = re.fullmatch(r"`(\w+)`", cells[i_field])
        if m:
            assert m.group(1) not in rows, f"`{m.group(1)}` listed twice in the `{preset}` table"
            rows[m.group(1)] = cells[i_value]
    return rows


def _number(cell: str) -> float:
    m = re.match(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)", cell)
    assert m, f"value cell {cell!r} does not start with a number"
    return float(m.group(1))


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_parameter_is_in_its_table_with_its_value(preset):
    robot = PRESETS[preset]()
    rows = parameter_table(MODELS.read_text(), preset)
    fields = [f.name for f in dataclasses.fields(robot)]
    missing = [name for name in fields if name not in rows]
    assert not missing, f"docs/models.md `{preset}` table lacks {missing}"
    stale = sorted(set(rows) - set(fields))
    assert not stale, f"docs/models.md `{preset}` table lists non-fields {stale}"
    for name in fields:
        value = getattr(robot, name)
        if isinstance(value, str):  # a choice of model (axle_share): the table quotes it
            assert rows[name].strip() == f'"{value}"', (
                f"{preset}.{name}: docs/models.md says {rows[name]!r}, the preset has {value!r}"
            )
            continue
        actual = float(np.asarray(value))
        documented = _number(rows[name])
        assert abs(documented - actual) <= VALUE_RTOL * abs(actual), (
            f"{preset}.{name}: docs/models.md says {documented!r}, the preset has {actual!r}"
        )


def test_table_parser_sees_a_wrong_value():
    text = "### X (`robocar_c80`)\n\n| field | value |\n|---|---|\n| `l` | 0.71 |\n| `h` | 0.35 |\n"
    rows = parameter_table(text, "robocar_c80")
    assert rows == {"l": "0.71", "h": "0.35"}
    assert abs(_number(rows["l"]) - 0.70) > VALUE_RTOL * 0.70


# Pointers out of the repository: the project's shared notes, absolute paths, file URLs.
_OUTSIDE = [
    (re.compile(r"/work\b"), "an absolute path under /work"),
    (re.compile(r"\bshared/"), "a path into a shared folder"),
    (re.compile(r"shared notes", re.I), "the project's shared notes"),
    (re.compile(r"MODELS\.md"), "docs/models.md (the project's notes, not in the repository)"),
    (re.compile(r"DESIGN\.md"), "DESIGN.md (the project's notes, not in the repository)"),
    (re.compile(r"\bspec/"), "a spec/ folder outside the repository"),
    (re.compile(r"file://"), "a file URL"),
]


@pytest.mark.parametrize("doc", USER_DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_no_pointer_outside_the_repository(doc):
    text = doc.read_text()
    for pattern, what in _OUTSIDE:
        for m in pattern.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            raise AssertionError(f"{doc.relative_to(REPO)}:{line} points to {what}: {m.group()!r}")


def github_anchors(text: str) -> set[str]:
    """The anchors GitHub gives the headings of a markdown text."""
    anchors, seen = set(), {}
    for ln in _FENCE.sub("", text).splitlines():
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", ln)
        if not m:
            continue
        slug = re.sub(r"[^a-z0-9 _-]", "", m.group(1).lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        anchors.add(slug if n == 0 else f"{slug}-{n}")
    return anchors


def test_anchor_rules():
    text = "# The smooth sign, and `w`\n## Corrections to the paper's equations\n## A\n## A\n"
    assert github_anchors(text) == {
        "the-smooth-sign-and-w", "corrections-to-the-papers-equations", "a", "a-1",
    }  # fmt: skip


def _links(doc: Path):
    text = _FENCE.sub("", doc.read_text())
    text = re.sub(r"`[^`\n]*`", "", text)  # code spans are not links
    for m in _LINK.finditer(text):
        yield m.group(1)


@pytest.mark.parametrize("doc", USER_DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_resolve(doc):
    checked = 0
    for target in _links(doc):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:, ...
            assert not target.startswith("file:"), f"{doc.name}: file URL {target}"
            continue
        where, _, anchor = target.partition("#")
        assert not where.startswith("/"), f"{doc.name}: absolute link {target}"
        dest = (doc.parent / where).resolve() if where else doc
        assert dest == REPO or REPO in dest.parents, f"{doc.name}: {target} leaves the repository"
        assert dest.exists(), f"{doc.name}: link {target} points to a missing file"
        if anchor and dest.suffix == ".md":
            assert anchor in github_anchors(dest.read_text()), (
                f"{doc.name}: link {target}: no heading with anchor #{anchor} in "
                f"{dest.relative_to(REPO)}"
            )
        checked += 1
    if doc.name == "README.md":
        assert checked > 0, "README.md should link docs/models.md"


def test_readme_links_the_model_and_cli_docs():
    targets = {t.partition("#")[0] for t in _links(REPO / "README.md")}
    assert {"docs/models.md", "docs/cli.md"} <= targets
