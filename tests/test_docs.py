"""The documents' links and pictures point at files of the repository: a reader of a fresh clone
(or of the repository's web page) sees every picture RESULTS.md and the README show."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _tracked() -> set[Path]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True)
    return {(ROOT / p).resolve() for p in out.stdout.decode().split("\0") if p}


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_relative_link_of_a_document_is_a_file_under_version_control(doc: Path) -> None:
    tracked = _tracked()
    tracked_dirs = {q for p in tracked for q in p.parents}
    missing = []
    for target in LINK.findall(doc.read_text()):
        path = target.split("#", 1)[0]
        if not path or re.match(r"[a-z]+:", path):  # an anchor of the same page, a URL
            continue
        resolved = (doc.parent / path).resolve()
        if resolved not in tracked and resolved not in tracked_dirs:
            missing.append(target)
    assert not missing, (
        f"{doc.relative_to(ROOT)} links files the repository does not hold: {missing}"
    )
