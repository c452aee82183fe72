"""References resolve inside the repository: no file cites the paper notes that live outside it, no
file names a path outside the checkout, every `docs/paper.md#anchor` names a section that exists,
and every relative Markdown link in docs/ (and the top-level pages) reaches a file of the tree.

A published clone is all a reader has; a reference that only resolves on the authors' machine is a
broken reference. The documentation site's own strict build is `make docs` (CI runs it).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
THIS = Path(__file__).resolve()

# A cited file that is not in the repository, by name (the digest it was replaced by is docs/paper.md).
OUTSIDE_NAMES = re.compile(r"PAPER-NOTES|shared/paper|000_ba01be4c")
# An absolute path into a machine's own folders. /tmp is allowed: it appears only as the output folder
# of an example command (`--out /tmp/fly`), which is the reader's machine, not ours.
OUTSIDE_PATHS = re.compile(r"(?<![\w.:/-])/(?:work|home|root|opt|mnt|Users|srv|shared)/")
PAPER_REF = re.compile(r"(?:docs/)?paper\.md#([\w-]+)")
MD_LINK = re.compile(r"\]\(([^)\s]+)\)")


def tracked_files() -> list[Path]:
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, text=True, check=True, timeout=30
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout (an sdist or a wheel): the tracked files are unknown")
    return [ROOT / name for name in out.split("\0") if name]


def text_files() -> dict[Path, str]:
    texts = {}
    for path in tracked_files():
        if path == THIS or not path.is_file():
            continue
        try:
            texts[path] = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:  # images, meshes, .npz: no references to check
            continue
    return texts


def slug(heading: str) -> str:
    """The anchor GitHub and mkdocs (toc's default slugify) both give a heading."""
    text = re.sub(r"[^\w\s-]", "", heading).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def anchors(markdown: str) -> set[str]:
    return {slug(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*$", markdown, flags=re.MULTILINE)}


def test_slug_matches_the_renderers():
    assert slug("D13. l_max") == "d13-l_max"
    assert slug("The printed formulation stalls") == "the-printed-formulation-stalls"
    assert slug("D5. Heat rate factor") == "d5-heat-rate-factor"


def test_no_reference_to_a_file_outside_the_repository():
    offenders = [
        f"{path.relative_to(ROOT)}:{n}: {line.strip()}"
        for path, text in text_files().items()
        for n, line in enumerate(text.splitlines(), 1)
        if OUTSIDE_NAMES.search(line) or OUTSIDE_PATHS.search(line)
    ]
    assert not offenders, "references outside the repository (point into docs/paper.md):\n" + "\n".join(offenders)


def test_the_outside_path_pattern_catches_what_it_must():
    assert OUTSIDE_PATHS.search("see /work/shared/paper/notes.md")
    assert OUTSIDE_PATHS.search("(/home/me/x.toml)")
    assert not OUTSIDE_PATHS.search("recon worlds fly --out /tmp/fly")
    assert not OUTSIDE_PATHS.search("sandbox/work/x.py and https://example.org/opt/x")
    assert OUTSIDE_NAMES.search("(PAPER-NOTES item 9)")


def test_every_paper_anchor_exists():
    known = anchors((ROOT / "docs" / "paper.md").read_text(encoding="utf-8"))
    assert {"heat-law", "defaults", "the-printed-formulation-stalls", "d13-l_max"} <= known
    cited = {
        (path.relative_to(ROOT), m.group(1)) for path, text in text_files().items() for m in PAPER_REF.finditer(text)
    }
    assert len(cited) >= 20, f"only {len(cited)} references into docs/paper.md: did the pattern break?"
    missing = sorted(f"{p}: #{a}" for p, a in cited if a not in known)
    assert not missing, "anchors that docs/paper.md does not have:\n" + "\n".join(missing)


def test_relative_markdown_links_resolve():
    pages = [p for p in text_files() if p.suffix == ".md"]
    assert len(pages) >= 20
    broken = []
    for page in pages:
        for m in MD_LINK.finditer(page.read_text(encoding="utf-8")):
            target = m.group(1)
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue  # a URL or an anchor on the same page
            file_part, _, anchor = target.partition("#")
            resolved = (page.parent / file_part).resolve()
            if not resolved.is_relative_to(ROOT):
                broken.append(f"{page.relative_to(ROOT)}: {target} (leaves the repository)")
            elif resolved.parent == ROOT / "docs" / "lessons" / "code":  # generated at build time
                if not (ROOT / "lessons" / resolved.with_suffix(".py").name).is_file():
                    broken.append(f"{page.relative_to(ROOT)}: {target} (no such lesson)")
            elif not resolved.exists():
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and resolved.suffix == ".md" and anchor not in anchors(resolved.read_text(encoding="utf-8")):
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such section)")
    assert not broken, "broken links:\n" + "\n".join(broken)


# -- the documentation site's table of contents (the strict build itself is `make docs`, in CI) -----
NAV_ENTRY = re.compile(r"^\s*-\s+(?:[^:\n]+:\s+)?(\S+\.md)\s*$", flags=re.MULTILINE)
GENERATED = "lessons/code/"  # pages docs/hooks/lessons.py writes from lessons/*.py at build time
OFF_NAV = {"data/candidate-claims.md"}  # a data file's notes, linked from the page that uses them


def test_every_page_is_in_the_site_navigation_and_every_entry_exists():
    nav = NAV_ENTRY.findall((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    docs = ROOT / "docs"
    pages = {str(p.relative_to(docs)) for p in docs.rglob("*.md") if "hooks" not in p.parts}
    assert len(nav) >= 30
    missing = sorted(pages - set(nav) - OFF_NAV)
    assert not missing, f"pages not in mkdocs.yml's nav (add them): {missing}"
    lessons = {f"{GENERATED}{p.stem}.md" for p in (ROOT / "lessons").glob("[0-9][0-9]_*.py")}
    absent = sorted(e for e in nav if e not in pages and e not in lessons)
    assert not absent, f"nav entries with no page: {absent}"
    assert lessons <= set(nav), f"lesson pages not in the nav: {sorted(lessons - set(nav))}"


def test_the_api_reference_names_modules_that_exist():
    targets = [
        m.group(1)
        for page in (ROOT / "docs" / "api").glob("*.md")
        for m in re.finditer(r"^::: ([\w.]+)\s*$", page.read_text(encoding="utf-8"), flags=re.MULTILINE)
    ]
    assert {"sandbox.model.heat", "sandbox.control.nmpc", "sandbox.sim.plant", "sandbox.scenario"} <= set(targets)
    for target in targets:
        rel = Path(*target.split("."))
        assert (ROOT / rel.with_suffix(".py")).is_file() or (ROOT / rel / "__init__.py").is_file(), target
