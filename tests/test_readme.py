"""The README and docs/ stand on their own: short README, commands CI runs, links that resolve."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
DOCS = sorted((ROOT / "docs").glob("*.md"))


def _quick_start_commands() -> list[str]:
    section = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```bash\n(.*?)\n```", section, re.DOTALL)


def test_readme_is_at_most_300_lines():
    assert len(README.splitlines()) <= 300


def test_quick_start_is_two_single_line_commands_that_make_a_venv_and_ci_runs_the_second():
    commands = _quick_start_commands()
    assert len(commands) == 2 and all("\n" not in command for command in commands)
    assert all(
        command.startswith("python3 -m venv .venv && . .venv/bin/activate && ") for command in commands
    )
    ci = (ROOT / ".ci" / "run").read_text()
    assert commands[1] in ci.splitlines()
    assert '"$status" -eq 5' in ci and "exit 1" in ci  # no tests collected is a failure


def test_known_limitations_come_before_the_quick_start():
    assert README.index("## Known limitations") < README.index("## Quick start")
    for section in ("## Performance", "## OCP solver"):
        assert section in README


def test_nothing_shipped_cites_documents_the_package_does_not_ship():
    shipped = [
        ROOT / "README.md",
        *DOCS,
        *(ROOT / "oip_drake").rglob("*.py"),
        *(ROOT / "examples").rglob("*"),
    ]
    for path in shipped:
        if path.is_file() and path.suffix in (".md", ".py", ".json"):
            text = path.read_text()
            assert "DESIGN" not in text and "../shared" not in text, path


@pytest.mark.parametrize("page", [ROOT / "README.md", *DOCS], ids=lambda path: path.name)
def test_relative_links_resolve(page):
    for target, anchor in re.findall(r"\]\(([^)#\s]+)(?:#([^)]*))?\)", page.read_text()):
        if "://" in target:
            continue
        resolved = (page.parent / target).resolve()
        assert resolved.exists(), f"{page.name}: {target}"
        if anchor and resolved.suffix == ".md":
            assert anchor in _heading_anchors(resolved), f"{page.name}: {target}#{anchor}"


def _heading_anchors(page: Path) -> set[str]:
    """The anchors GitHub gives the headings of ``page``: lower case, punctuation dropped, spaces
    as hyphens."""
    headings = re.findall(r"^#+ (.+)$", page.read_text(), flags=re.M)
    return {re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-") for heading in headings}
