"""Every relative link and ``docs/<page>.md#anchor`` reference in the repository's markdown and code resolves,
and nothing points outside the repository."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SKIP = {".venv", ".git", "swarmd.egg-info", "runs", "bench_results", "node_modules"}


def files(*suffixes):
    return sorted(p for p in ROOT.rglob("*") if p.suffix in suffixes and not SKIP & set(p.relative_to(ROOT).parts))


def anchors(md: Path) -> set[str]:
    text = md.read_text()
    out = set(re.findall(r'<a id="([^"]+)"', text))
    for h in re.findall(r"^#+\s+(.*)$", text, re.M):  # GitHub's heading slugs
        out.add(re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-"))
    return out


def problems(path: Path) -> list[str]:
    text = path.read_text()
    bad = []
    refs = []
    if path.suffix == ".md":
        for m in re.finditer(r"\]\(([^)\s]+)\)", text):
            t = m.group(1)
            if not t.startswith(("http://", "https://", "mailto:")):
                refs.append((path.parent, t))
    for m in re.finditer(r"\b((?:docs|deploy)/[\w/.-]+\.md)(#[\w-]+)?", text):
        refs.append((ROOT, m.group(1) + (m.group(2) or "")))
    for base, t in refs:
        target, _, frag = t.partition("#")
        dest = (base / target).resolve() if target else path.resolve()
        if not dest.exists():
            bad.append(f"{t}: no such file")
        elif frag and dest.suffix == ".md" and frag not in anchors(dest):
            bad.append(f"{t}: no such anchor")
    return bad


@pytest.mark.parametrize("path", files(".md", ".py", ".toml"), ids=lambda p: str(p.relative_to(ROOT)))
def test_links_resolve(path):
    bad = problems(path)
    assert not bad, f"{path.relative_to(ROOT)}: {bad}"


def test_nothing_points_outside_the_repository():
    outside = "../" + "shared"  # spelled in two pieces so that this file does not match itself
    hits = [str(p.relative_to(ROOT)) for p in files(".md", ".py", ".toml", ".service", "")
            if p.is_file() and outside in p.read_text(errors="ignore")]
    assert not hits, f"files pointing outside the repository: {hits}"


def test_docs_label_history_by_date_not_by_work_period():
    """docs/design.md §8: measurement history is dated; a work period's number means nothing to a reader."""
    period = re.compile(r"\bsession [0-9]", re.I)
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in [*files(".md")] if "docs" in p.parts or p.name == "README.md"
            for i, line in enumerate(p.read_text().splitlines(), 1) if period.search(line)]
    assert not hits, f"work-period labels in the docs: {hits}"
