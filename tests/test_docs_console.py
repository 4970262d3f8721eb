"""Every console block of README.md and docs/*.md runs in a test, or says on the page why it cannot.

A console block is a code block of commands: fenced as `console`, `bash`, `sh` or `shell`, or any
other code block (fenced without a language, or indented) with a line starting with a prompt (`$ `,
`>>> `) or made only of commands (`agentpkg ...`, `runtime ...`, `python ...`). Each one is either

- run by a test: `RUN_BY` maps (page, the block's first command) to the test that runs it, or
  (page, a section heading) for a walk-through a test runs section by section; or
- marked on the line above it with `<!-- illustrative: why it is not run -->`.

docs/architecture.md ("Docs that run") is the convention as writers read it. The blocks this module
runs itself are the cheap ones: agentpkg and runtime commands on a fresh temporary home and the
embedded registry (or a served one on a free loopback port), each through bash as printed, from a
folder holding copies of the repository files they name. What a block shows must be printed, in
order (paths of the temporary home read as the page's `~` or `/home/me`; digests, and where a
trained model's figures are shown, numbers, masked); `...` stands for what the page leaves out.
"""
from __future__ import annotations

import ast
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import httpx
import pytest
from markdown_it import MarkdownIt

ROOT = Path(__file__).resolve().parent.parent
CONSOLE_LANGUAGES = {"console", "bash", "sh", "shell", "shell-session"}
PROMPTS = ("$ ", ">>> ")
COMMAND = re.compile(r"(agentpkg|runtime|python|pip|make|curl|createuser|createdb|pg_dump|pg_restore)( |$)")
ILLUSTRATIVE = re.compile(r"\s*<!--\s*illustrative:(.*?)-->\s*", re.S)
CONVENTION = "docs/architecture.md, \"Docs that run\""
THIS = "tests/test_docs_console.py"

RUN_BY: dict[tuple[str, str], str] = {
    ("README.md", "agentpkg verify agents/low_reach_ur5e"): f"{THIS}::test_the_readme_tour_runs_as_printed",
    ("README.md", "agentpkg init my_agent --env Pendulum-v1"):
        "tests/test_byo_journey.py::test_the_readme_byo_journey_runs_as_printed",
    ("README.md", "agentpkg publish examples/modules/panda_stacker.toml"):
        f"{THIS}::test_the_readme_composite_commands_are_the_walkthroughs",
    ("README.md", "runtime check wrong_robot.toml"): f"{THIS}::test_the_readme_stack_that_does_not_fit_is_refused_as_shown",
    ("docs/certificates.md", "python -m agentpkg.runtime.certify_eval agents/low_reach_ur5e --evaluator reach_pybullet "
                             "--episodes 50 --seed 7 --json"): f"{THIS}::test_the_certify_worker_runs_by_hand",
    ("docs/certificates.md", "curl -s $REGISTRY/api/v1/registry-key"): f"{THIS}::test_a_served_registry_session_runs_as_printed",
    **{("docs/tutorial-publish-your-agent.md", section): "tests/test_tutorial.py::test_the_tutorial_runs_as_printed"
       for section in ("## 2. Train (here: PPO on Pendulum-v1 for a few seconds)", "## 3. Export to an agent folder",
                       "## 4. Evaluate it, and record the result", "## 5. Publish and install",
                       "## 6. Load it from Python", "## 7. Evaluate the installed agent",
                       "## 8. An image agent: a CNN on frames of your own environment",
                       "## 9. A recurrent agent: RecurrentPPO", "## What else the exporter takes")},
    ("docs/perception.md", "agentpkg publish agents/high_stacking"):
        "tests/test_camera_gif.py::test_the_camera_stack_run_docs_perception_md_shows_runs_as_printed",
    ("docs/python-api.md", 'agent = agentpkg.load("agents/low_reach_ur5e")'):
        "tests/test_python_api_page.py::test_the_python_api_session_runs_as_printed",
    ("docs/composites.md", "## Walk-through"): "tests/test_composites_walkthrough.py::test_the_composites_walkthrough_runs_as_printed",
    ("docs/deploy.md", 'mkdir -p "$BACKUP" && pg_dump --format=custom --file="$BACKUP/registry.dump" "$DATABASE"'):
        "tests/test_registry_workers.py::"
        "test_a_registry_backed_up_with_pg_dump_and_its_folder_restores_and_installs_the_same_bytes",
    ("docs/manifest.md", "agentpkg verify my_agent"): f"{THIS}::test_a_mistyped_kind_is_refused_as_shown",
    ("docs/manifest.md", "agentpkg export ppo_pendulum.zip my_pendulum --env Pendulum-v1 --vecnormalize vecnormalize.pkl"):
        "tests/test_byo_journey.py::test_the_export_commands_docs_manifest_shows_run",
    **{("docs/ros2.md", command): "tests/test_ros2_node.py::test_the_commands_docs_ros2_node_md_shows_print_what_it_shows"
       for command in ("runtime ros2 node low_reach_ur5e@1.1.1",
                       "runtime ros2 node ik --robot ur5e --remap jointstates:=/x --stale-after 0.01")},
    ("docs/multiprocess.md", "runtime run examples/grid_planner_stack.toml --episodes 3 --transport zenoh"):
        f"{THIS}::test_a_stack_runs_over_zenoh_as_printed",
    ("docs/ros2.md", "runtime run examples/grid_planner_stack.toml --episodes 3 --transport ros2"):
        f"{THIS}::test_a_stack_runs_over_ros2_as_printed",
    ("docs/recording.md", "runtime run examples/grid_planner_stack.toml --episodes 2 --record run.mcap"):
        "tests/test_record.py::test_the_command_docs_recording_md_shows_runs_as_printed",
    ("docs/registry.md", "agentpkg search"): f"{THIS}::test_bad_registry_settings_are_listed_as_shown",
    ("docs/registry.md", "curl -s http://127.0.0.1:8765/api/v1/agents/low_reach_ur5e/versions/9.9.9"):
        f"{THIS}::test_a_served_registry_session_runs_as_printed",
    ("docs/registry.md", "agentpkg serve --port 8765 --data /srv/agentpkg"):
        f"{THIS}::test_a_served_registry_session_runs_as_printed",
    ("docs/registry.md", "export AGENTPKG_REGISTRY=http://127.0.0.1:8765"):
        f"{THIS}::test_a_served_registry_session_runs_as_printed",
    ("docs/robots.md", "## Add your arm, step by step"):
        "tests/test_robots_walkthrough.py::test_the_add_your_arm_walkthrough_runs_as_printed",
    ("docs/robots.md", "agentpkg init mine --robot x/../../robot.toml --joints a,b --observation box:3 --action box:2"):
        f"{THIS}::test_a_robot_path_is_refused_as_shown",
    ("docs/runtime.md", "runtime run examples/panda_stack.toml --episodes 20 --shapes tower,column"):
        f"{THIS}::test_a_goal_kind_the_high_level_does_not_solve_is_refused_as_shown",
    ("docs/runtime.md", "runtime run examples/grid_planner_stack.toml --episodes 3 --report out"):
        "tests/test_hostile_runtime_inputs.py::test_the_output_refusal_docs_runtime_md_shows_is_what_runtime_prints",
    ("docs/tasks.md", "runtime run tests/data/assistant_flat_panda.toml --episodes 1 --shapes 'tower>table>back'"):
        "tests/test_assistant_flat.py::test_the_command_docs_tasks_md_shows_for_the_flat_assistant_runs",
}

# The lead engineer is rewriting these two pages: their blocks are neither run nor marked yet. Empty
# this set as they are covered (RUN_BY) or marked; the tests below fail on an entry that no longer
# names an uncovered block of these pages.
LEAD_PAGES = ("docs/tutorial-publish-your-agent.md", "docs/python-api.md")
PENDING_LEAD: set[tuple[str, str]] = {
}


# --- finding the blocks -------------------------------------------------------------------------

@dataclass(frozen=True)
class Block:
    page: str
    line: int  # 1-based, the block's first line (its fence, for a fenced block)
    key: str  # its first command, without prompt or trailing comment ("... (2)" for a repeated one)
    sections: tuple[str, ...]  # the headings it sits under, outermost first ("## Walk-through")
    lines: tuple[str, ...]
    illustrative: str | None  # the reason given by the marker above it


@dataclass
class Step:
    command: str
    shown: list[str] = field(default_factory=list)


def is_console(language: str, lines: list[str]) -> bool:
    body = [line.strip() for line in lines if line.strip()]
    if language in CONSOLE_LANGUAGES:
        return True
    if language or not body:
        return False
    commands = [line for line in body if not line.startswith("#")]
    return any(line.startswith(PROMPTS) for line in body) or bool(commands) and all(COMMAND.match(c) for c in commands)


def first_command(lines: tuple[str, ...]) -> str:
    """The block's identifier: its first prompted line (else its first command), without the prompt
    and a trailing comment, its spaces collapsed."""
    body = [line.strip() for line in lines if line.strip()]
    prompted = next((line.partition(" ")[2] for line in body if line.startswith(PROMPTS)), None)
    line = prompted if prompted is not None else next(line for line in body if not line.startswith("#"))
    return " ".join(re.sub(r"\s#\s.*$", "", line).split())


def console_blocks(page: str, text: str | None = None) -> list[Block]:
    """The console blocks of a page (path relative to the repository), in order."""
    text = (ROOT / page).read_text(encoding="utf-8") if text is None else text
    tokens = MarkdownIt("commonmark").parse(text)
    headings: list[tuple[int, str]] = []
    found: list[Block] = []
    seen: dict[str, int] = {}
    for i, token in enumerate(tokens):
        if token.type == "heading_open":
            level = int(token.tag[1])
            headings = [h for h in headings if h[0] < level] + [(level, f"{token.markup} {tokens[i + 1].content}")]
        if token.type not in ("fence", "code_block") or token.map is None:
            continue
        language = token.info.strip().split(" ")[0] if token.type == "fence" else ""
        lines = tuple(token.content.splitlines())
        if not is_console(language, list(lines)):
            continue
        marker = ILLUSTRATIVE.fullmatch(tokens[i - 1].content) if i and tokens[i - 1].type == "html_block" else None
        key = first_command(lines)
        seen[key] = seen.get(key, 0) + 1
        found.append(Block(page, token.map[0] + 1, key if seen[key] == 1 else f"{key} ({seen[key]})",
                           tuple(h for _, h in headings), lines,
                           " ".join(marker.group(1).split()) if marker else None))
    return found


@cache
def all_blocks() -> tuple[Block, ...]:
    pages = ["README.md", *sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "docs").glob("*.md"))]
    return tuple(block for page in pages for block in console_blocks(page))


def block(page: str, key: str) -> Block:
    found = [b for b in all_blocks() if (b.page, b.key) == (page, key)]
    assert len(found) == 1, f"{page} has no console block whose first command is {key!r}"
    return found[0]


def steps(lines: tuple[str, ...] | list[str]) -> list[Step]:
    """(command, the lines shown after it) for each `$ ` line; a trailing backslash continues it.
    A block without prompts is a list of commands, one a line (comments aside)."""
    if not any(line.startswith("$ ") for line in lines):
        return [Step(line.strip()) for line in lines if line.strip() and not line.lstrip().startswith("#")]
    found: list[Step] = []
    pending = ""
    for line in lines:
        if pending:
            pending += " " + line.strip()
        elif line.startswith("$ "):
            pending = line[2:]
        elif found:
            found[-1].shown.append(line)
        if pending.endswith("\\"):
            pending = pending[:-1].rstrip()
        elif pending:
            found.append(Step(pending))
            pending = ""
    return found


# --- which test runs which block ----------------------------------------------------------------

def covered_by(found: Block, run_by: dict[tuple[str, str], str]) -> str | None:
    for key in (found.key, *found.sections):
        if (found.page, key) in run_by:
            return run_by[found.page, key]
    return None


def coverage_problems(blocks, run_by, pending=frozenset()) -> list[str]:
    """What is wrong with the blocks' coverage, one line per block, every block at once."""
    problems = []
    for found in blocks:
        where, runner = f"{found.page}:{found.line}: the console block `{found.key}`", covered_by(found, run_by)
        if runner and found.illustrative is not None:
            problems.append(f"{where} is run by {runner} and also marked illustrative: remove the marker")
        elif found.illustrative == "":
            problems.append(f"{where} is marked illustrative without a reason: say why it is not run "
                            "(<!-- illustrative: needs a GPU -->)")
        elif runner is None and found.illustrative is None and (found.page, found.key) not in pending:
            problems.append(f"{where} is neither run by a test nor marked illustrative: run it in a test and add "
                            f'("{found.page}", "{found.key}") to RUN_BY in {THIS}, or put '
                            f"<!-- illustrative: WHY --> on the line above it ({CONVENTION})")
    return problems


def test_every_console_block_runs_in_a_test_or_says_why_not():
    problems = coverage_problems(all_blocks(), RUN_BY, PENDING_LEAD)
    assert not problems, "\n" + "\n".join(problems)


def test_an_unmarked_block_is_named_with_its_page_line_and_what_to_do():
    page = "\n".join(["# A page", "", "```console", "$ agentpkg verify x   # checks it", "ok", "```", "",
                      "<!-- illustrative: needs a GPU -->", "", "    runtime run big.toml", "",
                      "<!-- illustrative: -->", "```", "$ runtime check y.toml", "```", "",
                      "```toml", "agentpkg = 1", "```", "", "    diagram ─▶ not a command"])
    blocks = console_blocks("docs/x.md", page)
    assert [(b.line, b.key, b.illustrative) for b in blocks] == [
        (3, "agentpkg verify x", None), (10, "runtime run big.toml", "needs a GPU"), (13, "runtime check y.toml", "")]
    problems = coverage_problems(blocks, {("docs/x.md", "runtime run big.toml"): "tests/t.py::test_big"})
    assert problems == [
        'docs/x.md:3: the console block `agentpkg verify x` is neither run by a test nor marked illustrative: '
        f'run it in a test and add ("docs/x.md", "agentpkg verify x") to RUN_BY in {THIS}, or put '
        f"<!-- illustrative: WHY --> on the line above it ({CONVENTION})",
        "docs/x.md:10: the console block `runtime run big.toml` is run by tests/t.py::test_big and also marked "
        "illustrative: remove the marker",
        "docs/x.md:13: the console block `runtime check y.toml` is marked illustrative without a reason: say why it "
        "is not run (<!-- illustrative: needs a GPU -->)"]


def _strings(test: str) -> tuple[set[str], set[str]] | None:
    """The string constants of a test's module and of the test function itself (None if either is missing)."""
    path, _, name = test.partition("::")
    if not (ROOT / path).is_file():
        return None
    tree = ast.parse((ROOT / path).read_text(encoding="utf-8"))
    function = next((node for node in tree.body if isinstance(node, ast.FunctionDef) and node.name == name), None)

    def constants(node: ast.AST) -> set[str]:
        return {c.value for c in ast.walk(node) if isinstance(c, ast.Constant) and isinstance(c.value, str)}

    return None if function is None else (constants(tree), constants(function))


def test_every_entry_of_run_by_names_a_block_and_a_test_that_runs_it():
    """A renamed block or test is caught here, not taken for coverage. A test of this module names the
    block's first command; a test of another module reads the page (names it) or runs the block's
    commands (holds each of them)."""
    problems = []
    for (page, key), test in RUN_BY.items():
        where = f"RUN_BY[{page!r}, {key!r}]"
        blocks = [b for b in all_blocks() if b.page == page and key in (b.key, *b.sections)]
        strings = _strings(test)
        if not blocks:
            problems.append(f"{where}: {page} has no console block or section of that name")
        if strings is None:
            problems.append(f"{where}: {test} does not exist")
            continue
        module, function = strings
        commands = [step.command for b in blocks for step in steps(b.lines)]
        if test.startswith(f"{THIS}::"):
            if key not in function:
                problems.append(f"{where}: {test} does not name the block it runs")
        elif not any(text.endswith(Path(page).name) for text in module) and \
                not all(any(command in text for text in module) for command in commands):
            problems.append(f"{where}: {test.partition('::')[0]} neither reads {page} nor holds its commands")
    assert not problems, "\n" + "\n".join(problems)


def test_pending_lead_holds_only_uncovered_blocks_of_the_two_pages_being_rewritten():
    uncovered = {(b.page, b.key) for b in all_blocks() if covered_by(b, RUN_BY) is None and b.illustrative is None}
    stale = sorted(entry for entry in PENDING_LEAD if entry[0] not in LEAD_PAGES or entry not in uncovered)
    assert not stale, f"these PENDING_LEAD entries are covered, marked or gone: remove them: {stale}"


# --- running blocks -----------------------------------------------------------------------------

def masked(line: str, home: Path, numbers: bool) -> str:
    """A printed line as the page writes it: the home as ~, digests masked, spacing collapsed; with
    numbers, every number masked too (a trained model's figures)."""
    line = line.replace(str(home), "~").replace("/home/me", "~")
    line = re.sub(r"[0-9a-f]{12,}(\.\.\.)?", "<sha>", line)
    if numbers:
        line = re.sub(r"-?\d[\d,]*(\.\d+)?(e[-+]?\d+)?", "#", line)
    return " ".join(line.split())


def missing(said: list[str], shown: list[str], home: Path, numbers: bool = False) -> list[str]:
    """The shown lines that are not printed, in order (a `...` in a line stands for anything)."""
    printed = [masked(line, home, numbers) for line in said]
    absent, at = [], 0
    for line in (masked(s, home, numbers) for s in shown if s.strip() and s.strip() != "..."):
        pattern = re.compile(".*".join(re.escape(part) for part in line.split("...")))
        found = next((i for i in range(at, len(printed)) if pattern.fullmatch(printed[i])), None)
        if found is None:
            absent.append(line)
        else:
            at = found + 1
    return absent


def test_shown_lines_must_be_printed_in_order_and_dots_stand_for_what_is_left_out(tmp_path):
    said = [f"installed x 1.0 -> {tmp_path}/.agentpkg/agents/x  (sha256 0123456789abcdef0123)", "registry: r",
            "  - low (a 1.1.1) is bound to panda (7 joints: j1, j2), but ...", "done"]
    shown = ["installed x 1.0 -> ~/.agentpkg/agents/x (sha256 fedcba987654...)", "...",
             "  - low (a 1.1.1) is bound to panda (7 joints: j1, ...), but ...", "done"]
    assert missing(said, shown, tmp_path) == []
    assert missing(said, ["done", "registry: r"], tmp_path) == ["registry: r"]  # out of order
    assert missing(said, ["installed x 2.0 -> ~/.agentpkg/agents/x"], tmp_path) != []
    assert missing(said, ["installed x 2.0 -> ~/.agentpkg/agents/x (sha256 <sha>)"], tmp_path, numbers=True) == []


class Shell:
    """Runs printed commands through bash in `cwd`, with a home of its own (HOME and AGENTPKG_HOME);
    an `export NAME=VALUE` step is kept for the steps after it."""

    def __init__(self, cwd: Path, home: Path, replace: dict[str, str] | None = None):
        self.cwd, self.home, self.replace = cwd, home, replace or {}
        home.mkdir(parents=True, exist_ok=True)
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("AGENTPKG_")}
        self.env.update(HOME=str(home), AGENTPKG_HOME=str(home / ".agentpkg"), COLUMNS="200", PYTHONUNBUFFERED="1",
                        PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")

    def sub(self, text: str) -> str:
        for old, new in self.replace.items():
            text = text.replace(old, new)
        return text

    def run(self, step: Step, numbers: bool = False) -> list[str]:
        """Runs one step; it must exit 1 if it shows an error, else 0, and print what it shows."""
        command, shown = self.sub(step.command), [self.sub(line) for line in step.shown]
        if command.startswith("export "):
            name, _, value = command.removeprefix("export ").partition("=")
            self.env[name] = value.strip("'\"")
            return []
        done = subprocess.run(["bash", "-c", command], cwd=self.cwd, env=self.env, stdin=subprocess.DEVNULL,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=300)
        said = done.stdout.splitlines()
        refused = any(line.strip() for line in shown) and next(s for s in shown if s.strip()).startswith("error: ")
        assert "Traceback" not in done.stdout, f"$ {command}\n{done.stdout}"
        assert done.returncode == (1 if refused else 0), f"$ {command}: exit {done.returncode}\n{done.stdout}"
        absent = missing(said, shown, self.home, numbers)
        assert not absent, f"$ {command} did not print\n" + "\n".join(absent) + "\n-- it printed:\n" + done.stdout
        return said

    def run_block(self, found: Block, numbers: bool = False) -> None:
        for step in steps(found.lines):
            self.run(step, numbers)


def workdir(tmp_path: Path, *parts: str) -> Path:
    """A folder holding copies of the repository files the commands name (nothing is written in the clone)."""
    work = tmp_path / "work"
    work.mkdir()
    for part in parts:
        source, target = ROOT / part, work / part
        target.parent.mkdir(parents=True, exist_ok=True)
        if source.is_dir():
            shutil.copytree(source, target, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(source, target)
    return work


@pytest.fixture(scope="module")
def published(tmp_path_factory) -> Path:
    """A home whose registry holds high_stacking and low_reach_panda, as a page takes for done (make
    demo publishes the shipped agents); published once, copied into each test's home."""
    base = tmp_path_factory.mktemp("published")
    shell = Shell(workdir(base, "agents/high_stacking", "agents/low_reach_panda"), base / "home")
    for folder in ("agents/high_stacking", "agents/low_reach_panda"):
        shell.run(Step(f"agentpkg publish {folder}"))
    return base / "home"


def shell_with_agents(published: Path, tmp_path: Path, work: Path) -> Shell:
    shutil.copytree(published, tmp_path / "home")
    return Shell(work, tmp_path / "home")


def test_the_readme_tour_runs_as_printed(tmp_path):
    work = workdir(tmp_path, "agents/low_reach_ur5e", "agents/high_stacking", "examples/ur5e_stack.toml")
    Shell(work, tmp_path / "home").run_block(block("README.md", "agentpkg verify agents/low_reach_ur5e"))


def test_the_readme_stack_that_does_not_fit_is_refused_as_shown(published, tmp_path):
    found = block("README.md", "runtime check wrong_robot.toml")
    assert "# ur5e_stack.toml with low_reach_panda@^1" in found.lines[0]
    work = workdir(tmp_path)
    text = (ROOT / "examples" / "ur5e_stack.toml").read_text()
    (work / "wrong_robot.toml").write_text(text.replace('"low_reach_ur5e@^1"', '"low_reach_panda@^1"'))
    shell_with_agents(published, tmp_path, work).run_block(found)


def test_the_readme_composite_commands_are_the_walkthroughs():
    """docs/composites.md's walk-through runs in tests/test_composites_walkthrough.py; the README's
    composite block is its commands, with the output the walk-through shows."""
    walkthrough = {step.command: step.shown for b in all_blocks() if b.page == "docs/composites.md"
                   and "## Walk-through" in b.sections for step in steps(b.lines)}
    readme = steps(block("README.md", "agentpkg publish examples/modules/panda_stacker.toml").lines)
    for step in readme:
        command = re.sub(r"\s+#\s.*$", "", step.command)
        assert command in walkthrough, f"{command} is not a command of docs/composites.md's walk-through"
        assert step.shown == walkthrough[command][:len(step.shown)], command


def test_a_mistyped_kind_is_refused_as_shown(tmp_path):
    work = workdir(tmp_path)
    shell = Shell(work, tmp_path / "home")
    shell.run(Step("agentpkg init my_agent --env Pendulum-v1"))
    manifest = work / "my_agent" / "agent.toml"
    manifest.write_text(manifest.read_text().replace('kind = "agent"', 'kind = "agnet"', 1))
    shell.run_block(block("docs/manifest.md", "agentpkg verify my_agent"))


def test_a_robot_path_is_refused_as_shown(tmp_path):
    Shell(workdir(tmp_path), tmp_path / "home").run_block(block(
        "docs/robots.md",
        "agentpkg init mine --robot x/../../robot.toml --joints a,b --observation box:3 --action box:2"))


def test_bad_registry_settings_are_listed_as_shown(tmp_path):
    """The page's registry is /srv/agentpkg; here a folder with the settings file the message describes."""
    registry = tmp_path / "srv" / "agentpkg"
    registry.mkdir(parents=True)
    (registry / "registry.toml").write_text('max_upload_bytes = "64 MiB"\ndatabase_url = "mongodb://db/agentpkg"\n')
    shell = Shell(workdir(tmp_path), tmp_path / "home", replace={"/srv/agentpkg": str(registry)})
    shell.env["AGENTPKG_REGISTRY"] = str(registry)
    shell.run_block(block("docs/registry.md", "agentpkg search"))


def test_a_goal_kind_the_high_level_does_not_solve_is_refused_as_shown(published, tmp_path):
    shell = shell_with_agents(published, tmp_path, workdir(tmp_path, "examples/panda_stack.toml"))
    shell.run_block(block("docs/runtime.md", "runtime run examples/panda_stack.toml --episodes 20 --shapes tower,column"))


def test_the_certify_worker_runs_by_hand(tmp_path):
    work = workdir(tmp_path, "agents/low_reach_ur5e", "agents/high_stacking", "agents/high_arrange")
    found = block("docs/certificates.md", "python -m agentpkg.runtime.certify_eval agents/low_reach_ur5e --evaluator "
                                          "reach_pybullet --episodes 50 --seed 7 --json")
    shell = Shell(work, tmp_path / "home")
    for step in steps(found.lines):
        report = json.loads(shell.run(step)[-1])
        assert report["evaluator"] in step.command and "failed" not in report, report


def test_a_stack_runs_over_zenoh_as_printed(tmp_path):
    work = workdir(tmp_path, "examples/grid_planner_stack.toml")
    Shell(work, tmp_path / "home").run_block(block(
        "docs/multiprocess.md", "runtime run examples/grid_planner_stack.toml --episodes 3 --transport zenoh"))


def test_a_stack_runs_over_ros2_as_printed(tmp_path, ros_domain):
    work = workdir(tmp_path, "examples/grid_planner_stack.toml")
    Shell(work, tmp_path / "home").run_block(block(
        "docs/ros2.md", "runtime run examples/grid_planner_stack.toml --episodes 3 --transport ros2"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_served_registry_session_runs_as_printed(tmp_path):
    """docs/registry.md's "Commands" on a free loopback port and a temporary /srv/agentpkg, then its
    error answer and the registry-key request of docs/certificates.md, with curl."""
    port, data = _free_port(), tmp_path / "srv" / "agentpkg"
    work = workdir(tmp_path, "agents/low_reach_ur5e")
    shell = Shell(work, tmp_path / "home", replace={"8765": str(port), "/srv/agentpkg": str(data)})
    [serve] = steps(block("docs/registry.md", "agentpkg serve --port 8765 --data /srv/agentpkg").lines)
    log = tmp_path / "serve.log"
    with open(log, "wb") as out:
        server = subprocess.Popen(["bash", "-c", f"exec {shell.sub(serve.command)}"], cwd=work, env=shell.env,
                                  stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        _wait_until_serving(f"http://127.0.0.1:{port}", server, log)
        said = log.read_text().split("INFO:")[0].splitlines()
        absent = missing(said, [shell.sub(line) for line in serve.shown], shell.home)
        assert not absent, f"agentpkg serve did not print {absent}:\n{log.read_text()}"
        shell.run_block(block("docs/registry.md", "export AGENTPKG_REGISTRY=http://127.0.0.1:8765"))
        if shutil.which("curl") is None:
            pytest.skip("curl is not installed: the session ran, the two curl requests did not")
        shell.run_block(block("docs/registry.md",
                              "curl -s http://127.0.0.1:8765/api/v1/agents/low_reach_ur5e/versions/9.9.9"))
        shell.env["REGISTRY"] = f"http://127.0.0.1:{port}"
        [key] = steps(block("docs/certificates.md", "curl -s $REGISTRY/api/v1/registry-key").lines)
        shape = re.findall(r'"(\w+)":', key.command.partition("#")[2])
        assert sorted(json.loads(shell.run(key)[-1])) == sorted(shape) == ["key_id", "public_key"]
    finally:
        server.terminate()
        server.wait(timeout=30)


def _wait_until_serving(url: str, server: subprocess.Popen, log: Path) -> None:
    """Until the server answers, or exits (a hang is pytest's timeout)."""
    while True:
        try:
            if httpx.get(f"{url}/api/v1/health", timeout=5).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        assert server.poll() is None, f"agentpkg serve exited before it answered:\n{log.read_text()[-3000:]}"
        time.sleep(0.2)
