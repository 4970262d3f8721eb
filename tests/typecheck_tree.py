"""`python -m tests.typecheck_tree DIR`: a tree of links that lays the sources out as they are installed.

Installed, `./manifests` is `agentpkg.manifests` (pyproject's package-dir mapping); an editable
install maps the names with an import hook, which mypy cannot follow. This builds DIR/agentpkg/
with a link per top-level folder, so `cd DIR && mypy -p agentpkg.manifests` checks the same files
under the names the code imports.
"""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SUBPACKAGES = ("manifests", "registry_server", "client", "runtime", "agents")


def build(target: Path) -> None:
    if target.exists():
        shutil.rmtree(target)
    package = target / "agentpkg"
    package.mkdir(parents=True)
    for name in sorted(p.name for p in (ROOT / "agentpkg").iterdir() if p.suffix == ".py"):
        (package / name).symlink_to(ROOT / "agentpkg" / name)
    for name in SUBPACKAGES:
        (package / name).symlink_to(ROOT / name, target_is_directory=True)


if __name__ == "__main__":
    build(Path(sys.argv[1]).resolve())
