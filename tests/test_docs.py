"""The API reference (docs/api/, built by `mkdocs build --strict` in `.ci/run`) covers every module."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _modules() -> set[str]:
    package = ROOT / "src" / "multihyrl"
    found = set()
    for path in package.rglob("*.py"):
        parts = path.relative_to(package).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if parts and not (parts[0] == "artifacts" and len(parts) > 1):  # artifacts/: the shipped files
            found.add("multihyrl." + ".".join(parts))
    return found


def _documented() -> set[str]:
    names = set()
    for page in (ROOT / "docs" / "api").glob("*.md"):
        names.update(line[4:].strip() for line in page.read_text().splitlines() if line.startswith("::: "))
    return names


def test_every_module_has_a_place_in_the_api_reference():
    missing = sorted(_modules() - _documented())
    assert not missing, f"add these to a page of docs/api/: {missing}"
    assert not sorted(_documented() - _modules()), "docs/api/ names modules that do not exist"


def test_every_api_page_is_in_the_site_navigation():
    nav = (ROOT / "mkdocs.yml").read_text()
    assert all(f"api/{page.name}" in nav for page in (ROOT / "docs" / "api").glob("*.md"))
