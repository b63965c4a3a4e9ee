"""The README fits on a page and its links resolve; the user guide (docs/, mkdocs.yml) builds.

`mkdocs build --strict` fails on a link to a missing page or anchor and on a page left out
of the nav (mkdocs.yml, `validation`), so a page moved or renamed without its links fails here.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
README_MAX_LINES = 250
# [text](target) and ![alt](target), the target up to a space (a title) or the closing parenthesis
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)[^)]*\)")


def relative_links(markdown: str) -> list[str]:
    """The link targets of `markdown` that are paths in the repository (no scheme, no bare anchor)."""
    targets = LINK.findall(re.sub(r"```.*?```", "", markdown, flags=re.S))
    return [t for t in targets if not re.match(r"[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


def test_the_readme_fits_on_a_page():
    lines = README.read_text().count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines; move detail into docs/"


def test_every_relative_link_of_the_readme_points_to_a_file():
    links = relative_links(README.read_text())
    assert links, "README.md links into docs/"
    missing = [t for t in links if not (ROOT / t.split("#", 1)[0]).exists()]
    assert not missing, f"README.md links to files that do not exist: {missing}"


def test_relative_links_are_found_and_a_missing_one_is_reported():
    text = "see [a](docs/a.md#x), ![p](img/p.png \"t\"), [w](https://x.org), [s](#here)\n```\n[c](no.md)\n```"
    assert relative_links(text) == ["docs/a.md#x", "img/p.png"]


def test_the_user_guide_builds_strictly(tmp_path):
    build = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file",
                            str(ROOT / "mkdocs.yml"), "--site-dir", str(tmp_path / "site")],
                           capture_output=True, text=True, timeout=240)
    assert build.returncode == 0, build.stderr
    assert (tmp_path / "site" / "index.html").is_file()
    assert (tmp_path / "site" / "hifi_vessel" / "index.html").is_file()


def build_copy(tmp_path: Path, page: str, text: str) -> subprocess.CompletedProcess:
    """`mkdocs build --strict` of a copy of the guide with `text` appended to docs/`page`."""
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copy(ROOT / "mkdocs.yml", tmp_path / "mkdocs.yml")
    with open(tmp_path / "docs" / page, "a") as f:
        f.write(text)
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                           str(tmp_path / "site")], cwd=tmp_path, capture_output=True, text=True, timeout=240)


@pytest.mark.parametrize("page, text, reported", [
    ("index.md", "\nSee [the missing page](missing.md).\n", "missing.md"),
    ("index.md", "\nSee [a missing section](scenarios.md#no-such-section).\n", "no-such-section"),
    ("not_in_nav.md", "# A page the nav leaves out\n", "not_in_nav.md"),
])
def test_a_broken_link_or_a_page_left_out_of_the_nav_fails_the_build(tmp_path, page, text, reported):
    build = build_copy(tmp_path, page, text)
    assert build.returncode != 0
    assert reported in build.stderr
