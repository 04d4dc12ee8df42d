"""The project's own pages stay true: docs/architecture.md names every module it maps, the
README stays a newcomer's page, and no page links to what is not there."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ARCHITECTURE = ROOT / "docs" / "architecture.md"


def _mapped_names(folder: Path) -> list[str]:
    """How the page names each module of ``folder``: ``name.py`` at the top, ``sub/name.py`` in a subpackage."""
    return [p.relative_to(folder).as_posix() for p in sorted(folder.glob("*.py")) + sorted(folder.glob("*/*.py"))
            if (folder / p.relative_to(folder).parts[0]).is_file() or (p.parent / "__init__.py").is_file()]


@pytest.mark.parametrize("package", ["hmbench", "estimators"])
def test_architecture_page_names_every_module(package):
    text = ARCHITECTURE.read_text(encoding="utf-8")
    names = [n for n in _mapped_names(ROOT / package) if package == "hmbench" or n != "__init__.py"]
    if package == "estimators":  # estimators/cnn/ is one row, its modules named in it without the folder
        names = [n.removeprefix("cnn/") for n in names if n != "cnn/__init__.py"]
    missing = [n for n in names if f"`{n}`" not in text]
    assert not missing, f"docs/architecture.md does not name {package}/{', '.join(missing)}: add a row for each"


def test_architecture_page_names_every_dataset_package():
    text = ARCHITECTURE.read_text(encoding="utf-8")
    packages = [p.name for p in sorted((ROOT / "datasets").iterdir()) if (p / "__init__.py").is_file()]
    assert packages and all(f"`{name}/`" in text for name in packages), packages


# -- the README is a newcomer's page; every page's links lead somewhere ----------------------

README = ROOT / "README.md"
README_MAX_WORDS = 3000
PAGES = [README, *sorted((ROOT / "docs").rglob("*.md"))]

_FENCE = re.compile(r"^(```|~~~).*?^\1", re.MULTILINE | re.DOTALL)
_CODE_SPAN = re.compile(r"`[^`\n]*`")
_LINK = re.compile(r"!?\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_HEX_RUN = re.compile(r"(?<![0-9A-Za-z])[0-9a-f]{7,40}(?![0-9A-Za-z])")
_HEADING = re.compile(r"^#{1,6}[ \t]+(.+?)[ \t]*#*[ \t]*$", re.MULTILINE)


def _prose(text: str) -> str:
    """The text without fenced code blocks and inline code (where brackets are not links)."""
    return _CODE_SPAN.sub("", _FENCE.sub("", text))


def relative_links(text: str) -> list[str]:
    """The targets of a page's Markdown links and images that are paths, not URLs."""
    return [t for t in _LINK.findall(_prose(text)) if not re.match(r"[A-Za-z][A-Za-z0-9+.-]*:", t)]


def anchor(heading: str) -> str:
    """GitHub's anchor for a heading: its text lower-cased, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading).replace("`", "").replace("*", "")
    return re.sub(r"[^\w\- ]", "", text.lower()).replace(" ", "-")


def anchors(text: str) -> set[str]:
    """Every heading's anchor in a page, with GitHub's -1, -2 for repeats."""
    seen: dict[str, int] = {}
    out = set()
    for heading in _HEADING.findall(_FENCE.sub("", text)):
        slug = anchor(heading)
        out.add(slug if slug not in seen else f"{slug}-{seen[slug]}")
        seen[slug] = seen.get(slug, 0) + 1
    return out


def commit_like(text: str) -> list[str]:
    """Runs of 7-40 lower-case hex digits that mix digits and letters, as commit hashes do."""
    return [run for run in _HEX_RUN.findall(text) if re.search(r"[0-9]", run) and re.search(r"[a-f]", run)]


def test_the_readme_is_a_newcomers_page_of_at_most_3000_words():
    words = len(README.read_text(encoding="utf-8").split())
    assert words <= README_MAX_WORDS, (
        f"README.md has {words} words (at most {README_MAX_WORDS}): move detail to a page under docs/ and link it")


def test_the_readme_names_no_commit():
    text = README.read_text(encoding="utf-8")
    found = commit_like(text)
    git = shutil.which("git")
    if git and (ROOT / ".git").exists():  # an all-digit or all-letter run may be a commit too
        for run in set(_HEX_RUN.findall(text)) - set(found):
            probe = subprocess.run([git, "-C", str(ROOT), "cat-file", "-e", f"{run}^{{commit}}"],
                                   capture_output=True)
            if probe.returncode == 0:
                found.append(run)
    assert not found, f"README.md names commits {found}: timings tied to a commit belong in docs/timing.md"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_lead_to_files_and_headings_that_exist(page):
    text = page.read_text(encoding="utf-8")
    broken = []
    for target in relative_links(text):
        path, _, fragment = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target} (no such file)")
        elif fragment and dest.suffix == ".md" and fragment not in anchors(dest.read_text(encoding="utf-8")):
            broken.append(f"{target} (no such heading)")
    assert not broken, f"{page.relative_to(ROOT)}: broken links {broken}"


def test_the_link_checks_catch_what_they_are_for():
    page = ("See [the docs](docs/x.md#a-b), ![fig](img/a.png) and [site](https://example.org).\n"
            "`[not](a-link.md)`\n```\n[nor](this.md)\n# not a heading\n```\n## A `b`: c, d\n")
    assert relative_links(page) == ["docs/x.md#a-b", "img/a.png"]
    assert anchors(page) == {"a-b-c-d"}
    assert anchor("GoPro files (`--datasets gopro:FILE_OR_DIR`)") == "gopro-files---datasets-goprofile_or_dir"
    assert commit_like("at 7e3eaa0, 4 min 3 s (fingerprint `8e44c8f2`); 1000000 pairs; a facade") == [
        "7e3eaa0", "8e44c8f2"]
