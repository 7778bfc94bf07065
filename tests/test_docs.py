"""The documentation: links between pages resolve, the README stays a front door, every docs
page is reachable, and the prose speaks of the project rather than of its history.

Pure text checks (no torch or lerobot imports), so they run in a fraction of a second.
"""

import re
from pathlib import Path

import pytest

REPO = Path(__file__).parent.parent
README = REPO / "README.md"
DOCS = REPO / "docs"
INDEX = DOCS / "index.md"

# Pages whose links are checked.
LINKED_PAGES = [README, REPO / "ARCHITECTURE.md", REPO / "notebooks" / "README.md",
                *sorted(DOCS.glob("*.md"))]
# Pages whose prose must carry no history (issue numbers, commit hashes).
PROSE_PAGES = [README, REPO / "notebooks" / "README.md", *sorted(DOCS.glob("*.md"))]

FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.M | re.S)
INLINE_CODE = re.compile(r"(`+)(?:(?!\1).)+?\1", re.S)
# [text](target) or [text](target "title"); images ![alt](target) too.
LINK = re.compile(r"!?\[(?:[^\]\\]|\\.)*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^ {0,3}(#{1,6})[ \t]+(.+?)[ \t]*#*[ \t]*$", re.M)
ISSUE = re.compile(r"\bissue \d+", re.I)
HEX = re.compile(r"\b[0-9a-f]{7,40}\b", re.I)


def strip_code(text):
    """The page without fenced code blocks and inline code spans (kept as blanks, so that line
    numbers stay as they were)."""
    text = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)
    return INLINE_CODE.sub(" ", text)


def slug(heading):
    """GitHub's anchor of a heading: markup removed, lower case, punctuation other than '-'
    and '_' dropped, spaces to '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # [text](link) -> text
    text = text.replace("`", "").lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(page):
    """Every heading anchor of a page, with GitHub's -1, -2 suffixes for repeated headings."""
    seen = {}
    result = set()
    for match in HEADING.finditer(FENCE.sub("", page.read_text(encoding="utf-8"))):
        base = slug(match.group(2))
        count = seen.get(base, 0)
        seen[base] = count + 1
        result.add(base if count == 0 else f"{base}-{count}")
    return result


def relative_links(page):
    """(line, target) of every relative link of a page, outside code."""
    text = strip_code(page.read_text(encoding="utf-8"))
    for match in LINK.finditer(text):
        target = match.group(1)
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:, ...
            continue
        yield text.count("\n", 0, match.start()) + 1, target


def test_slug_follows_githubs_rule():
    assert slug("Table 2 at the paper's scale") == "table-2-at-the-papers-scale"
    assert slug("Behaviour cloning (NN, NDP, CNN-DMP)") == "behaviour-cloning-nn-ndp-cnn-dmp"
    assert slug("HDF5 (robomimic's layout)") == "hdf5-robomimics-layout"
    assert slug("What `ndp-il report` does") == "what-ndp-il-report-does"
    assert slug("snake_case and-dash") == "snake_case-and-dash"


def test_code_is_not_scanned():
    text = "a\n```\n[x](missing.md) issue 12\n```\n`[y](gone.md)` [z](here.md)\n"
    stripped = strip_code(text)
    assert "missing.md" not in stripped and "gone.md" not in stripped
    assert "here.md" in stripped and stripped.count("\n") == text.count("\n")


@pytest.mark.parametrize("page", LINKED_PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_links_resolve(page):
    if not page.exists():
        pytest.skip(f"{page.name} does not exist")
    broken = []
    for line, target in relative_links(page):
        path, _, anchor = target.partition("#")
        target_file = (page.parent / path).resolve() if path else page
        if not target_file.exists():
            broken.append(f"{page.relative_to(REPO)}:{line}: {target} (no such file)")
            continue
        if anchor and target_file.suffix == ".md" and anchor not in anchors(target_file):
            broken.append(f"{page.relative_to(REPO)}:{line}: {target} (no heading #{anchor} "
                          f"in {target_file.relative_to(REPO)})")
    assert not broken, "\n".join(broken)


def test_readme_is_a_front_door():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) < 200, f"README.md has {len(lines)} lines; move detail into docs/"


def test_every_docs_page_is_linked_from_the_index_or_the_readme():
    linked = set()
    for page in (INDEX, README):
        for _, target in relative_links(page):
            path = target.partition("#")[0]
            if path:
                linked.add((page.parent / path).resolve())
    pages = [p for p in sorted(DOCS.glob("*.md")) if p != INDEX]
    assert pages, "docs/ holds no pages"
    orphans = [str(p.relative_to(REPO)) for p in pages if p.resolve() not in linked]
    assert not orphans, f"not linked from docs/index.md or README.md: {orphans}"


RESULTS_BLOCK = re.compile(r"<!-- results: .*?<!-- end results -->", re.S)


@pytest.mark.parametrize("page", PROSE_PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_prose_carries_no_history(page):
    """No issue numbers anywhere on the page, and no commit hashes in running text (hex inside
    code, such as a digest, is left alone). A hash is 7-40 hex digits with both a digit and a
    letter, so plain numbers and words are not taken for one."""
    raw = page.read_text(encoding="utf-8")
    problems = [f"line {raw.count(chr(10), 0, m.start()) + 1}: {m.group(0)!r}"
                for m in ISSUE.finditer(raw)]
    # a results block names the commit that measured it, by design (studies/readme_results.py)
    prose = RESULTS_BLOCK.sub(lambda m: "\n" * m.group(0).count("\n"), strip_code(raw))
    problems += [f"line {prose.count(chr(10), 0, m.start()) + 1}: {m.group(0)!r} (a commit hash?)"
                 for m in HEX.finditer(prose)
                 if re.search(r"\d", m.group(0)) and re.search(r"[a-f]", m.group(0), re.I)]
    assert not problems, f"{page.relative_to(REPO)}: " + "; ".join(problems)
