"""The user-facing text says what the tool is and does; its history lives in CHANGELOG.md and git.

Scanned for three kinds of history marker:

* development-period labels: "session 7", "sessions 9-10", "session 8's", "this session",
  "earlier sessions", a knob named ``..._session8``; pytest's ``scope="session"`` and the word
  on its own are not labels;
* commit hashes in prose: a run of 7-40 lowercase hex digits with at least one digit and one
  letter, standing alone (not part of a longer hex string such as a sha256 digest, not a ``0x``
  constant, not a decimal fraction or exponent such as ``1.01325e5``);
* machine names: CPU vendors and models (the figures' machines are described generically in
  benchmarks/README.md: cores, architecture, memory).

CHANGELOG.md is the one place history belongs and is not scanned. The code, parameter-file,
cycle-header, benchmark and script scans wait for the code scrub (``CODE_SCRUBBED``); README.md
and docs/ are checked now.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Flipped to True once the package, parameter files, cycle headers, benchmarks and scripts carry
# no history markers (the list of occurrences and their replacements is kept outside the tree).
CODE_SCRUBBED = True

PERIOD_LABELS = re.compile(
    r"(?<![A-Za-z])sessions?(?:\s+|_|-)?\d+"  # session 7, sessions 9-10, session_8, ..._session8
    r"|\bsession['\u2019]s\b"  # session's
    r"|\b(?:this|that|each|every|earlier|previous|prior|next|later|last|same|one|another|former)"
    r"\s+sessions?\b",  # this session, earlier sessions
    re.IGNORECASE,
)
HEX_RUN = re.compile(r"(?<![0-9A-Za-z_.+\-/])(0x)?([0-9a-f]{7,40})(?![0-9A-Za-z_])")
MACHINE_NAMES = re.compile(
    r"\b(?:AMD|EPYC|Xeon|Intel|Ryzen|Threadripper|Opteron|Graviton|Neoverse|Apple\s+M\d|Core\s+i[3579])\b"
)
_LINE_PREFIX = re.compile(r"^\s*(?:#+|//|\*|>)?\s?")


def _hashes(text: str) -> list[str]:
    found = []
    for m in HEX_RUN.finditer(text):
        token = m.group(2)
        if m.group(1):  # 0x... : a constant
            continue
        if not re.search(r"[a-f]", token) or not re.search(r"[0-9]", token):
            continue
        if re.fullmatch(r"\d+e\d+", token):  # 12e3456: an exponent, not a hash
            continue
        found.append(token)
    return found


def findings(text: str) -> list[tuple[int, str, str]]:
    """(line, kind, match) for every history marker in ``text``.

    Lines are joined (their comment markers stripped) before matching, so that a label broken
    over two lines ("before session\\n# 7") is found; the line reported is where it starts."""
    lines = text.splitlines()
    starts, parts, pos = [], [], 0
    for line in lines:
        body = _LINE_PREFIX.sub("", line, count=1)
        starts.append(pos)
        parts.append(body)
        pos += len(body) + 1
    joined = " ".join(parts)

    def line_of(offset: int) -> int:
        lo, hi = 0, len(starts) - 1
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if starts[mid] <= offset:
                lo = mid
            else:
                hi = mid - 1
        return lo + 1

    out = []
    for m in PERIOD_LABELS.finditer(joined):
        out.append((line_of(m.start()), "period label", m.group(0)))
    for m in MACHINE_NAMES.finditer(joined):
        out.append((line_of(m.start()), "machine name", m.group(0)))
    for n, line in enumerate(lines, start=1):  # hashes never span lines
        out.extend((n, "commit hash", h) for h in _hashes(line))
    return sorted(set(out))


def _csv_header(path: Path) -> str:
    """The ``# key: value`` header lines of a duty-cycle file (the data rows are numbers)."""
    head = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if not line.startswith("#"):
            break
        head.append(line)
    return "\n".join(head)


def _files(pattern: str) -> list[Path]:
    return sorted(p for p in ROOT.glob(pattern) if p.is_file() and "__pycache__" not in p.parts)


KINDS = {
    # kind: (files, reader, scanned before the code scrub)
    "readme": (lambda: [ROOT / "README.md"], None, True),
    "docs": (lambda: _files("docs/**/*.md"), None, True),
    "benchmarks_readme": (lambda: _files("benchmarks/README.md"), None, True),
    "results_readme": (lambda: _files("results/README.md"), None, True),
    "package_py": (lambda: _files("effcompare/**/*.py"), None, False),
    "architectures_toml": (lambda: _files("architectures/*.toml"), None, False),
    "duty_cycles_csv": (lambda: _files("duty_cycles/*.csv"), _csv_header, False),
    "benchmarks_py": (lambda: _files("benchmarks/*.py"), None, False),
    "scripts_py": (lambda: _files("scripts/*.py"), None, False),
}


@pytest.mark.parametrize("kind", list(KINDS))
def test_no_history_markers(kind):
    files, reader, now = KINDS[kind]
    if not now and not CODE_SCRUBBED:
        pytest.skip("code scrub pending merge")
    paths = files()
    if kind == "readme":
        assert paths[0].is_file(), "README.md is missing"
    problems = []
    for path in paths:
        text = reader(path) if reader else path.read_text(encoding="utf-8")
        for line, what, match in findings(text):
            problems.append(f"{path.relative_to(ROOT)}:{line}: {what} {match!r}")
    assert not problems, "history belongs in CHANGELOG.md and git log:\n" + "\n".join(problems)


def test_changelog_is_the_one_place_history_lives():
    """CHANGELOG.md exists and no scan reads it."""
    changelog = ROOT / "CHANGELOG.md"
    assert changelog.is_file()
    scanned = {p.resolve() for files, _, _ in KINDS.values() for p in files()}
    assert changelog.resolve() not in scanned


def test_readme_stays_inside_the_repository():
    """The README links and points to files of this repository only."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "../" not in text
    for target in re.findall(r"\]\(([^)#\s]+)", text):
        if re.match(r"[a-z]+://", target):
            continue
        assert (ROOT / target).exists(), f"README.md links to {target}, which is not in the repository"


@pytest.mark.parametrize(
    "text, kinds",
    [
        ("measured in session 7 on the sweep", {"period label"}),
        ("sessions 9-10 ran elsewhere", {"period label"}),
        ("the default before session\n    # 7, when", {"period label"}),
        ("session 8's staircase", {"period label"}),
        ("what this session changed", {"period label"}),
        ("knob staircase_rate_session8", {"period label"}),
        ("figures of commit 0d18ad0 and 3e473b3", {"commit hash"}),
        ("a 2-vCPU AMD EPYC VM", {"machine name"}),
        ("the Intel Xeon VM", {"machine name"}),
        ('@pytest.fixture(scope="session")', set()),
        ("sha256 9f86d081884c7d659a2feaa0c55ad015a3bf4f1b2b0b822cd15d6c15b0f00a08", set()),
        ("MASK = 0x1f2e3d4c5b6a", set()),
        ("p_atm = 1.01325e5  # [Pa]", set()),
        ("run 20240101-120000 and deadbeef", set()),
        ("a session-scoped fixture; one compiled session of work", set()),
        ("a current of 3 ampere, 12 Ampere-hours", set()),
    ],
)
def test_detector(text, kinds):
    """What counts as a history marker, and what does not."""
    assert {k for _, k, _ in findings(text)} == kinds
