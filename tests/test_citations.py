"""Citations resolve: the package, the lessons, the docs and the README cite the project's own
theory notes (``docs/theory/``) by label, and the literature, never documents a user does not
have.

* No file under ``pmpc_edu/``, ``lessons/`` or ``docs/``, nor ``README.md``, mentions the
  reconstruction notes or the house-style notes the project was started from (the words are
  matched whole and in capitals, so "spec" inside "kernelspec", "inspect" or "specific" is
  not a hit).
* Every label cited with a Sphinx role — ``:eq:`` / ``:ref:`` in docstrings and comments,
  ``{eq}`` / ``{ref}`` in Markdown and notebook cells — is defined by the notes, as a
  ``{math}`` ``:label:`` or a ``(label)=`` target.
* The notes define every label of the project's citation contract (the equation and
  modelling-choice labels below).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCANNED = [ROOT / "pmpc_edu", ROOT / "lessons", ROOT / "docs", ROOT / "README.md"]
TEXT_SUFFIXES = {".py", ".md", ".toml", ".ipynb", ".txt", ".rst", ".cfg", ".json", ".css"}

#: Forbidden citations: the reconstruction document and the house-style document by name.
FORBIDDEN = [
    re.compile(r"\bSPEC\b"),
    re.compile(r"\bSPEC\.md\b", re.I),
    re.compile(r"\bDESIGN\b"),
    re.compile(r"\bDESIGN\.md\b", re.I),
]

#: Role citations: :eq:`x`, :ref:`x`, :ref:`text <x>`, {eq}`x`, {ref}`x`, {ref}`text <x>`.
#: A role starts after a space, a bracket or a line start, so math such as ``\xi_{ref}`...``
#: (the end of a :math: role) is not a citation.
CITATION = re.compile(r"(?<![\w^_\\:}])(?::(?:eq|ref):|\{(?:eq|ref)\})`([^`]+)`")
#: Definitions in the notes.
EQ_LABEL = re.compile(r"^:label:\s*(\S+)\s*$", re.M)
TARGET = re.compile(r"^\(([A-Za-z0-9_.:-]+)\)=\s*$", re.M)

EQUATION_LABELS = """
eq-kinematics eq-kinetics eq-thruster-map eq-rk4 eq-rk4-jacobian eq-du-augmentation
eq-stage-cost eq-ocp eq-ancillary-riccati eq-covariance-recursion eq-thrust-covariance
eq-cantelli eq-gaussian eq-vp eq-tightened-state eq-tightened-input eq-bonferroni eq-vo-cone
eq-time-to-collision eq-obstacle-hinge eq-obstacle-halfplane eq-obstacle-chance
eq-ekf-predict eq-ekf-update eq-dob eq-terminal-dare eq-terminal-set eq-sqp-merit
eq-kkt-residual eq-cv-tracker eq-obstacle-violation eq-obstacle-violation-stage
""".split()
CHOICE_LABELS = """
choice-frames-signs choice-reference choice-calibration-targets choice-discretisation
choice-du-augmentation choice-thrust-covariance choice-observer choice-ekf-settings
choice-noise choice-traditional choice-obstacle-point choice-paper-obstacles
choice-vp-large-eps choice-violation choice-test-fixtures choice-names choice-calibration
choice-obstacle-per-stage choice-consistent-covariance choice-violation-statistic
choice-speedbox
""".split()


def scanned_files() -> list[Path]:
    files = []
    for entry in SCANNED:
        paths = [entry] if entry.is_file() else sorted(entry.rglob("*"))
        for p in paths:
            if p.is_file() and p.suffix in TEXT_SUFFIXES and "__pycache__" not in p.parts:
                files.append(p)
    return files


def defined_labels() -> set[str]:
    """Equation labels and section targets defined in the notes (``docs/**/*.md``)."""
    labels: set[str] = set()
    for md in (ROOT / "docs").rglob("*.md"):
        text = md.read_text()
        labels |= set(EQ_LABEL.findall(text)) | set(TARGET.findall(text))
    return labels


def cited_labels(text: str) -> list[str]:
    out = []
    for body in CITATION.findall(text):
        m = re.search(r"<([^<>]+)>\s*$", body)  # "text <label>"
        out.append((m.group(1) if m else body).strip())
    return out


def forbidden_mentions(text: str) -> list[tuple[int, str]]:
    hits = []
    for number, line in enumerate(text.splitlines(), start=1):
        if any(p.search(line) for p in FORBIDDEN):
            hits.append((number, line.strip()))
    return hits


# ---------------------------------------------------------------- the matchers themselves


@pytest.mark.parametrize(
    "line",
    ["see SPEC §3", "(SPEC D7)", "../shared/SPEC.md", "SPEC.md §1.5", "DESIGN.md Metrics",
     '(DESIGN "The convex subproblem")', "per spec.md"],
)
def test_forbidden_matcher_catches(line):
    assert forbidden_mentions(line)


@pytest.mark.parametrize(
    "line",
    ["kernelspec", "specific", "spectral radius", "inspect.signature", "importlib.util.find_spec",
     "DESIGNER", "the design of the observer", "respect", "a SPECTRUM"],
)
def test_forbidden_matcher_ignores(line):
    assert not forbidden_mentions(line)


def test_citation_matcher():
    text = (":eq:`eq-rk4` and :ref:`choice-noise`, {eq}`eq-ocp`, "
            "{ref}`the noise <choice-noise>`, :math:`x` and {doc}`model`")
    assert cited_labels(text) == ["eq-rk4", "choice-noise", "eq-ocp", "choice-noise"]
    assert cited_labels(r"error :math:`e = \xi - \xi_{ref}`; then :math:`x^{ref}`") == []


# ---------------------------------------------------------------- the project


def test_notes_define_the_contract_labels():
    labels = defined_labels()
    missing = [x for x in EQUATION_LABELS + CHOICE_LABELS if x not in labels]
    assert missing == []


def test_no_file_cites_documents_the_user_does_not_have():
    hits = []
    for path in scanned_files():
        for number, line in forbidden_mentions(path.read_text(errors="replace")):
            hits.append(f"{path.relative_to(ROOT)}:{number}: {line[:100]}")
    assert hits == [], f"{len(hits)} lines cite a document outside the project:\n" + "\n".join(
        hits[:60]
    )


def test_every_cited_label_is_defined():
    labels = defined_labels()
    unknown = []
    n = 0
    for path in scanned_files():
        for label in cited_labels(path.read_text(errors="replace")):
            n += 1
            if label not in labels:
                unknown.append(f"{path.relative_to(ROOT)}: {label}")
    assert unknown == []
    assert n > 50  # the package and the lessons do cite the notes
