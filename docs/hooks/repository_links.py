"""MkDocs hook: the repository files that the docs pages link to with `../` (CHANGELOG.md, the
shipped agents' training curves under src/) join the site and those links point at them, and the
CHANGELOG's links into docs/ point at the pages: a link that works on the repository's pages works
on the site too. Any other broken link still fails `--strict`."""

from __future__ import annotations

import re
from pathlib import Path

from mkdocs.structure.files import File

LINK = re.compile(r"\]\(\.\./([^)#\s]+)")


def _targets(docs_dir: Path) -> set[str]:
    found = set()
    for page in docs_dir.glob("*.md"):
        found.update(m.group(1) for m in LINK.finditer(page.read_text()))
    return found


def on_files(files, config):
    root = Path(config["docs_dir"]).parent
    for target in sorted(_targets(Path(config["docs_dir"]))):
        if (root / target).is_file():
            files.append(File(target, src_dir=str(root), dest_dir=config["site_dir"],
                              use_directory_urls=config["use_directory_urls"]))
    return files


def on_page_markdown(markdown, page, config, files):
    root = Path(config["docs_dir"]).parent
    if Path(page.file.abs_src_path).parent == root:  # a repository file (CHANGELOG.md) links into docs/
        return markdown.replace("](docs/", "](")
    if "/" in page.file.src_uri:  # only the top-level pages use ../ to leave docs/
        return markdown
    return LINK.sub(lambda m: f"]({m.group(1)}", markdown)
