"""One installed name: the repository's folders install as subpackages of `agentpkg`, nothing else.

`pyproject.toml` maps `agentpkg.manifests` to ./manifests (and so on for each top-level folder);
these tests check that the code only ever imports the installed names (a bare `import client`
would load a second copy of a module from the repository root, and fail everywhere else), that
the package list matches the folders, and that a built wheel adds exactly one top-level name.
"""
from __future__ import annotations

import ast
import importlib.metadata
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SUBPACKAGES = ("manifests", "registry_server", "client", "runtime", "agents")
SOURCES = [*SUBPACKAGES, "agentpkg", "tests", "bench"]
# a dotted path to one of the repository's modules, alone in a string ("runtime.demo", "client.cli.app:main")
DOTTED = re.compile(rf"^({'|'.join(SUBPACKAGES)})(\.\w+)+(:[\w.]+)?$")


def _module_exists(dotted: str) -> bool:
    head = ROOT.joinpath(*dotted.split(":")[0].split(".")[:2])
    return head.with_suffix(".py").is_file() or (head / "__init__.py").is_file()


def bare_names(path: Path) -> list[str]:
    """Every import of, or dotted string naming, a first-party module by its bare top-level name."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and DOTTED.match(node.value):
            names = [node.value] if _module_exists(node.value) else []
        else:
            continue
        found += [f"{path.relative_to(ROOT)}:{node.lineno}: {name}" for name in names
                  if name.split(".")[0].split(":")[0] in SUBPACKAGES]
    return found


def test_the_code_imports_only_the_installed_names():
    files = [path for folder in SOURCES for path in (ROOT / folder).rglob("*.py")]
    assert len(files) > 300
    bare = [line for path in files for line in bare_names(path)]
    assert not bare, "import these as agentpkg.<name>:\n" + "\n".join(bare)


def test_the_package_list_is_every_folder_with_an_init():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert config["package-dir"] == {f"agentpkg.{name}": name for name in SUBPACKAGES}
    folders = {"agentpkg"} | {"agentpkg." + ".".join(init.parent.relative_to(ROOT).parts)
                              for name in SUBPACKAGES for init in (ROOT / name).rglob("__init__.py")}
    assert sorted(config["packages"]) == sorted(folders)


def test_entry_points_name_installed_modules_that_load():
    entry_points = importlib.metadata.distribution("agentpkg").entry_points
    assert len(entry_points) >= 10
    for entry_point in entry_points:
        assert entry_point.value.startswith("agentpkg."), entry_point
        assert entry_point.load() is not None


def test_outside_the_repository_only_agentpkg_is_importable(tmp_path):
    code = ("import importlib.util, agentpkg.client.cli.app, agentpkg.runtime.cli.app; "
            f"print([n for n in {SUBPACKAGES!r} if importlib.util.find_spec(n)])")
    done = subprocess.run([sys.executable, "-I", "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    """The wheel built from a copy of the tracked files (setuptools builds in the source's build/)."""
    source, out = tmp_path_factory.mktemp("source"), tmp_path_factory.mktemp("wheel")
    for path in subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                               check=True).stdout.splitlines():
        if (ROOT / path).is_file():
            (source / path).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / path, source / path)
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                           "-w", str(out), str(source)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    (built,) = out.glob("agentpkg-*.whl")
    return zipfile.ZipFile(built)


def test_the_wheel_adds_one_top_level_name(wheel):
    tops = {name.split("/")[0] for name in wheel.namelist()}
    assert {top for top in tops if not top.endswith(".dist-info")} == {"agentpkg"}
    top_level = next(n for n in wheel.namelist() if n.endswith(".dist-info/top_level.txt"))
    assert wheel.read(top_level).decode().split() == ["agentpkg"]


def test_the_wheel_carries_the_data_files(wheel):
    names = set(wheel.namelist())
    tracked = subprocess.run(["git", "ls-files", *SUBPACKAGES], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout.split()
    data = [path for path in tracked if not path.endswith(".py")]
    assert data and all(f"agentpkg/{path}" in names for path in data), \
        sorted(path for path in data if f"agentpkg/{path}" not in names)
