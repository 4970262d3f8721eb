"""`runtime perturb STACK...`: the standard robustness suite, one row per perturbation, same trials.

Rows (`runtime.perturb.STANDARD`): none; each perturbation alone at its standard level; a push
into the neighbouring cell (one workspace pitch); observation noise and latency together; for a
stack whose world has a camera, the camera's perturbations too (each alone, a dim room with image
noise, a camera both moved and turned). Every row runs the same random trials (the first N of the
same draw). Three rows have targets (docs/robustness.md) and may run more episodes
(`--target-episodes`). `--write-doc` writes the results as markdown, each stack's table with the
command that made it, the date and the machine; the tables of other stacks already in the file
are kept, so a run over some stacks updates theirs.
"""
from __future__ import annotations

import datetime
import os
import platform
import re
import shlex
import sys
from collections import Counter
from pathlib import Path

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from agentpkg.client.cli.errors import err_console
from agentpkg.client.cli.options import RegistryOption, whole_number
from agentpkg.client.cli.output import console, print_json, safe_text
from agentpkg.client.cli.output_paths import check_outputs
from agentpkg.manifests.errors import ConfigError
from agentpkg.runtime.cli.app import app

# The runtime's modules (the session with the registry client, the worlds, onnxruntime) are imported
# inside the functions: `runtime --help` imports every command module (tests/test_cli_startup.py).

# condition -> (perturbations, target success rate or None); "push_cell" is filled in per stack
TARGETS = {"none": 0.99, "obs_noise+latency": 0.95, "push": 0.90, "push_cell": 0.90}


PHYSICAL = ("drop", "cube_mass", "cube_friction", "push")  # applied by the world to its bodies, if it can


def conditions(pitch: float, supports: frozenset[str] = frozenset(PHYSICAL),
               camera: bool = False) -> list[tuple[str, dict[str, float]]]:
    """The suite's rows for a stack whose world applies the perturbations `supports` (its
    `WorldInfo.perturbations`): a row needing a physical one it lacks is left out (a grid world has no
    cubes to weigh or push, and no time limit); the camera's rows only where the world has a camera."""
    from agentpkg.runtime import perturb

    S = perturb.STANDARD
    rows = [("none", {})]
    rows += [(key, {key: value}) for key, value in S.items()]
    rows.insert(rows.index(("push", {"push": S["push"]})) + 1, ("push_cell", {"push": pitch}))
    rows.append(("obs_noise+latency", {"obs_noise": S["obs_noise"], "latency_ms": S["latency_ms"]}))
    rows += [(name, {key: S[key] for key in keys}) for name, keys in CAMERA_ROWS.items()]
    cameras = set(perturb.CAMERA_KEYS)
    needs_world = set(PHYSICAL) | cameras
    return [(name, v) for name, v in rows
            if set(v) & needs_world <= set(supports) and (camera or not set(v) & cameras)]


# the camera's perturbations together: a dim room with image noise, a camera both moved and turned
CAMERA_ROWS = {"light+image_noise": ("light", "image_noise"), "camera_offset+tilt": ("camera_offset_mm", "camera_tilt_deg")}


def failure_kind(reason: str) -> str:
    """A failure reason without its numbers, so that like failures count together."""
    return re.sub(r"\s+", " ", re.sub(r"\(?-?\d[\d.,\s-]*\)?", "#", reason)).strip()


def run_row(stack: Path, condition: str, values: dict, trials, seed: int, registry, advance) -> dict:
    from agentpkg.runtime import perturb, session
    from agentpkg.runtime.cli.run import run_loaded

    loaded = session.load(stack, registry=registry)
    session.check(loaded)
    resolved = perturb.resolve(values)
    report = run_loaded(loaded, trials, seed, show_progress=False, perturbations=resolved,
                        on_episode=lambda _: advance())
    episodes = report["episodes"]
    n = len(episodes)
    successes = sum(e["success"] for e in episodes)
    target = TARGETS.get(condition)
    failures = Counter(failure_kind(e["failure"] or "failed") for e in episodes if not e["success"])
    pushes = [e.get("perturbation", {}).get("push") for e in episodes]
    return {
        "condition": condition, "perturbations": perturb.describe(resolved), "episodes": n,
        "successes": successes, "success_rate": successes / n if n else 0.0,
        "mean_decisions": round(sum(e["high_steps"] for e in episodes) / n, 2) if n else None,
        "mean_sim_time_s": round(sum(e["sim_time_s"] for e in episodes) / n, 2) if n else None,
        "failures": dict(failures.most_common()),
        **({"pushed": sum(1 for push in pushes if push and push.get("cube") is not None)} if resolved["push"] else {}),
        "target": target, "met": None if target is None else successes / n >= target - 1e-12,
        "derived": report["perturbations"].get("derived", {}),
    }


@app.command("perturb")
def perturb_suite(
    stacks: list[Path] = typer.Argument(..., help="the stack file(s)"),
    n_episodes: int = typer.Option(20, "--episodes", parser=whole_number(), help="random trials per row"),
    target_episodes: int | None = typer.Option(None, "--target-episodes", parser=whole_number(),
                                               help="trials for the rows with targets (default: --episodes)"),
    seed: int = typer.Option(0, "--seed", parser=whole_number(),
                             help="seed for the trials and every perturbation's draws"),
    only: str | None = typer.Option(None, "--rows", help="comma-separated conditions to run (default: all)"),
    shapes: str = typer.Option("tower", "--shapes", help="goal shapes to draw: tower, column, table (comma-separated)"),
    json_out: bool = typer.Option(False, "--json", help="print the results as JSON"),
    write_doc: Path | None = typer.Option(None, "--write-doc", help="write the results as markdown here"),
    jobs: int = typer.Option(1, "--jobs", parser=whole_number(),
                             help="rows run in this many processes at once (progress per row)"),
    registry: RegistryOption = None,
) -> None:
    """Run the standard perturbation suite: success rate, decisions and sim time per condition."""
    outputs = check_outputs({"--write-doc": write_doc}, inputs=stacks)
    if n_episodes < 1 or (target_episodes is not None and target_episodes < 1):
        raise ConfigError("--episodes and --target-episodes must be at least 1")
    if not 1 <= jobs <= 64:
        raise ConfigError(f"--jobs must be in [1, 64], not {jobs}")
    drawn = tuple(s.strip() for s in shapes.split(",") if s.strip())
    from agentpkg.manifests.package_io.files import write_atomic
    from agentpkg.manifests.stack import load_stack
    from agentpkg.runtime import perturb
    from agentpkg.runtime.registry_nodes import world_info
    from agentpkg.runtime.tasks import task_of
    from agentpkg.runtime.tasks.stacking import grid
    from agentpkg.runtime.trials import random_trials

    unknown = [s for s in drawn if s not in grid.SHAPES]
    if unknown or not drawn:
        raise ConfigError(f"--shapes: unknown shape {', '.join(unknown) or '(none)'}; known: {', '.join(grid.SHAPES)}")
    plans = []
    for stack in stacks:
        spec = load_stack(stack)[0]
        pitch = task_of(spec).workspace_of(spec, str(stack)).pitch
        rows = conditions(pitch, world_info(spec.world.kind).perturbations, camera=perturb.has_camera(spec))
        if only:
            wanted = [w.strip() for w in only.split(",") if w.strip()]
            names = [name for name, _ in rows]
            bad = [w for w in wanted if w not in names]
            if bad:
                raise ConfigError(f"--rows: unknown condition {', '.join(bad)}; known: {', '.join(names)}")
            rows = [row for row in rows if row[0] in wanted]
        plans.append((stack, rows))
    count = lambda name: (target_episodes or n_episodes) if name in TARGETS else n_episodes  # noqa: E731
    trials = random_trials(max(count(name) for _, rows in plans for name, _ in rows), seed, drawn)
    total = sum(count(name) for _, rows in plans for name, _ in rows)
    jobs_list = [(stack, name, values, trials[:count(name)], seed, registry) for stack, rows in plans
                 for name, values in rows]
    outputs.create_folders(lambda text: err_console.print(safe_text(text)))
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, disable=json_out) as progress:
        task = progress.add_task("perturb", total=total)
        if jobs == 1:
            rows_done = []
            for job in jobs_list:
                progress.update(task, description=safe_text(f"{job[0].stem}: {job[1]}"))
                rows_done.append(run_row(*job, lambda: progress.update(task, advance=1)))
        else:
            rows_done = _run_parallel(jobs_list, jobs, lambda n: progress.update(task, advance=n))
    results = [{"stack": str(stack), "rows": [row for job, row in zip(jobs_list, rows_done) if job[0] == stack]}
               for stack, _ in plans]
    command = "runtime perturb " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if sys.argv[1:2] == ["perturb"] \
        else "runtime perturb " + " ".join(shlex.quote(str(s)) for s in stacks)
    result = {"command": command, "seed": seed, "shapes": list(drawn), "machine": machine(),
              "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
              "stacks": results}
    if write_doc:
        earlier = write_doc.read_text(encoding="utf-8") if write_doc.is_file() else None
        write_atomic(write_doc, robustness_doc(result, earlier).encode())
    if json_out:
        print_json(result)
        return
    for stack in results:
        console.print(suite_table(stack))
    if write_doc:
        console.print(safe_text(f"written: {write_doc}"))


def _row_job(job) -> dict:
    return run_row(*job, lambda: None)


def _run_parallel(jobs_list: list, jobs: int, advance) -> list[dict]:
    """The rows in `jobs` processes (each row is independent: its own stack load and seeds)."""
    from concurrent.futures import ProcessPoolExecutor

    done: list[dict | None] = [None] * len(jobs_list)
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(_row_job, job): i for i, job in enumerate(jobs_list)}
        from concurrent.futures import as_completed

        for future in as_completed(futures):
            i = futures[future]
            done[i] = future.result()  # a row's error (a refusal) is raised here, as in one process
            advance(len(jobs_list[i][3]))
    return done


def machine() -> str:
    return f"{platform.machine()} {platform.processor() or ''}".strip() + \
        f", {os.cpu_count()} CPUs, Python {platform.python_version()}, {platform.system()}"


def suite_table(stack: dict) -> Table:
    table = Table(title=safe_text(stack["stack"]))
    for column in ("condition", "perturbations", "success", "target", "decisions / episode", "sim s / episode",
                   "failures"):
        table.add_column(column)
    for row in stack["rows"]:
        rate = f"{100 * row['success_rate']:.0f}% ({row['successes']}/{row['episodes']})"
        target = "" if row["target"] is None else \
            (f"[green]>= {100 * row['target']:.0f}%[/green]" if row["met"] else f"[red]>= {100 * row['target']:.0f}%[/red]")
        failures = "; ".join(f"{count}x {kind}" for kind, count in list(row["failures"].items())[:2])
        table.add_row(row["condition"], row["perturbations"], rate, target, str(row["mean_decisions"]),
                      str(row["mean_sim_time_s"]), safe_text(failures))
    return table


def robustness_doc(result: dict, earlier: str | None = None) -> str:
    """docs/robustness.md: one table per stack, each with how it was made, then what the perturbations
    are. The tables of stacks this run did not cover are kept from `earlier` (the file as it was)."""
    made = [f"Made with: `{result['command']}`  ",
            f"on {result['date']}, {result['machine']}; seed {result['seed']}, goal shapes: "
            f"{', '.join(result['shapes'])}.", ""]
    sections = stack_sections(earlier) if earlier else {}
    for stack in result["stacks"]:
        lines = [f"## {stack['stack']}", "", *made,
                 "| condition | perturbations | success | target | decisions / episode | sim s / episode | failures |",
                 "|---|---|---|---|---|---|---|"]
        for row in stack["rows"]:
            target = "" if row["target"] is None else \
                f"≥ {100 * row['target']:.0f}% {'met' if row['met'] else '**missed**'}"
            failures = "; ".join(f"{c}× {k}" for k, c in row["failures"].items()) or "-"
            pushed = f" (pushed in {row['pushed']})" if "pushed" in row else ""
            lines.append(f"| {row['condition']} | `{row['perturbations']}`{pushed} | {100 * row['success_rate']:.0f}% "
                         f"({row['successes']}/{row['episodes']}) | {target} | {row['mean_decisions']} | "
                         f"{row['mean_sim_time_s']} | {failures.replace('|', '/')} |")
        sections[stack["stack"]] = "\n".join(lines) + "\n"
    head = ["# Robustness: the standard perturbation suite", "",
            "Written by `runtime perturb --write-doc` (do not edit by hand; the text after the tables is in",
            "`runtime/cli/perturb.py`; a run over some stacks replaces their tables and keeps the others').",
            "What each perturbation does, and why the standard levels, is below.", ""]
    return "\n".join(head) + "\n" + "\n".join(sections.values()) + "\n" + DOC_TAIL.rstrip("\n") + "\n"


def stack_sections(text: str) -> dict[str, str]:
    """A robustness doc's stack sections (`## STACK` up to the next heading), by stack, in order."""
    tail = DOC_TAIL.splitlines()[0]
    sections: dict[str, str] = {}
    for block in re.split(r"(?m)^(?=## )", text.split(tail)[0]):
        if block.startswith("## "):
            sections[block.splitlines()[0][3:].strip()] = block.rstrip("\n") + "\n"
    return sections


DOC_TAIL = """## What each perturbation does

Set with `runtime run STACK --perturb KEY=VALUE,...` (any subset; the report records all keys with
their values, the seed and what was derived, and `runtime run STACK --from-report REPORT.json`
runs the same episodes again with the same results). All draws come from each episode's own seed,
one stream per purpose.

| key | range | what it does |
|---|---|---|
| `obs_noise=K` | 0-20 | Gaussian noise with K times the reach agent's training noise (its manifest's `randomization.noise_*`) on each world port it observes: joint positions, velocities, TCP position, tool axis, dt; perception's camera noise becomes K times its `noise_m` (never less than it) |
| `latency_ms=L` | 0-500 | every message from the world (its state) and to the world (joint velocity targets, gripper) arrives L ms later, rounded up to physics ticks (25 ms at 240 Hz: 6 ticks each way) |
| `drop=P` | 0-0.5 | each message on each wire (and each trigger) is lost with probability P; the receiver keeps the last value |
| `cube_mass=M` | 0.1-10 | the cubes' mass times M |
| `cube_friction=F` | 0.1-3 | the cubes' lateral friction coefficient times F (PyBullet multiplies the two bodies' coefficients: cube on table or finger ×F, cube on cube ×F²) |
| `push=D` | 0-0.2 m | once per episode, at a drawn time 1-6 s in (or the first moment after it) while the gripper is open and holds nothing, one cube resting on the table, with nothing on it, not in a goal cell and at least 12 cm from the TCP (or with the TCP 10 cm above the cube tops) is set D metres along a drawn grid axis (to a spot within a pitch + 3 cm of the workspace centre, clear of the other cubes and the TCP), at rest |
| `light=B` | 0-3 | camera stacks: the room's light times B, the lamp's brightness and the ambient light both (0.3: a dim room; 0: dark) |
| `light_elevation_deg=E` | 0-90° | camera stacks: the lamp E° above the table, from an azimuth drawn per episode (0, the default: the lab's lamp, 54° up from the front right) |
| `image_noise=N` | 0-100 | camera stacks: Gaussian noise of std N (in 0..255 levels) on every colour pixel of every frame, clipped to 0..255 |
| `camera_offset_mm=D` | 0-200 mm | camera stacks: the camera renders from D mm off its file's position (a direction drawn per episode, its view moved with it), while the camera node keeps believing the file |
| `camera_tilt_deg=A` | 0-20° | camera stacks: the camera's optical axis turned A° off its file's (towards a direction in the image drawn per episode, the horizon kept level), while the camera node keeps believing the file |

Standard levels (`runtime.perturb.STANDARD`): twice the noise the reach agents trained on; 25 ms
each way, about a networked controller's hop plus a camera pipeline; 5% of messages lost; a cube
half again as heavy and 30% slicker than the nominal beech cube (87.5 g, μ 0.65); a push of 4 cm,
within its cell, and one of a workspace pitch, into the neighbouring cell.

The camera keys are refused for a stack whose world has no camera (nothing would see them), and
the suite runs their rows only for a stack whose world has one (`params.camera`): a third of the
lab's light, a dim room; the lamp 10° above the table, from the side; image noise of 10 levels, a
cheap webcam's; the camera 1 cm off and 1° turned from where its file says, a mount knocked or a
calibration a little off; and two rows together, a dim room with the noise a camera's gain adds
there, and a camera both moved and turned. `runtime calibrate` measures where the camera really
is (docs/perception.md, "Calibration").

A push of a few cm leaves the cube off-centre in its cell (perception's grid is unchanged; the
middle level aims its descent at the cube where it is). A push of a pitch moves it into the
neighbouring cell: perception's grid changes, the middle level's belief follows what it observes,
and the high level re-plans from the new grid at its next decision. A cube in a goal cell is never
pushed: the grid cannot show a cube moved within its cell, so nothing could tell the high level
to fix it, and the world's success check would fail by design.

## Targets

RL low levels, both robots: ≥ 99% unperturbed, ≥ 95% with `obs_noise=2,latency_ms=25`, ≥ 90% with
a push (both push rows), over the random trials of the rows with targets (`--target-episodes`);
the other rows run `--episodes` trials, the first of the same draw.

## What it took (2026-12-15)

- **Latency: the reach agents.** Trained with actuation delays of 0-3 physics substeps (12.5 ms),
  both agents fell into a ±1.5 cm limit cycle under `latency_ms=25` (a 50 ms loop): the UR5e
  stack finished 0 of the 3 demo trials (the middle level's 4 s reach timeout), the Panda 0 of 3
  with noise and latency (grasps missed). `runtime/robots/reach_sim.py` now models delays past
  one policy period and both agents were retrained with 0-15 substeps (up to 62 ms, the loop of
  25 ms each way plus the sensor period); their cards say so (`delay_substeps [0, 15]`; Panda:
  training-sim within 5 mm 0.996, was 1.0; PyBullet within 5 mm still 1.0 over 200 goals, median
  reach 0.54 s, was 0.40). Same ONNX ports. Then 8 of 8 with noise and latency on each robot.
- **The middle level's belief.** It applied each action to its own prediction of the grid: after a
  grasp that missed, it believed the cube held and answered the high level's every new `grasp`
  with a no-op, 2,000 decisions until the time limit. It now sets its belief to the cubes it
  observes before each action (and opens the fingers if they closed on nothing).
- **Pushes.** A cube pushed 4 cm stays in its cell; grasping at the cell centre put a finger on it
  (4 of 8 failed). Grasps now aim at the observed cube. Carried cubes still go to the cell centre:
  aiming them at the cube below added the placing errors up (a UR5e tower 2 cm off the goal).
- **Lost messages.** The middle level sends a target not yet reached, and a gripper command while
  the fingers act, again every 0.25 s, and `step_done` again after 3 s without a decision (a lost
  close had left it believing a cube held that the fingers never took: 7 of 20 Panda episodes
  with `drop=0.05` ran out of time before). A release lifts to 4.5 cm, not to the cell boundary
  at 5 cm, where perception could read the TCP one cell up.

## The camera's perturbations (2026-12-24)

- **Light and image noise, at the standard levels, change nothing**: the same decisions and
  simulated time as unperturbed, on both robots. ArUco's adaptive threshold takes a dim room or
  noise alone, not both: in single rendered scenes (tests/test_camera_perturb.py) every cube is
  found with `light=0.1` or `image_noise=40`, half with `light=0.3,image_noise=30`, none with
  `light=0.1,image_noise=30` or `light=0.05`.
- **A camera off its file is what costs**: 1 cm or 1° alone, every episode stacked, though some
  spent hundreds of decisions (Panda with 1°: 113.7 an episode on average, 13.1 unperturbed); both
  together, 7 and 6 of 10. A grasp aims where the camera says the cube is, so the fingers close on
  it off its centre and the cube is set down as far off its cell: in a lost Panda episode the
  tower stood 8-16 mm off its cells, perception showed the goal filled, and the high level
  answered with no-ops until the time limit (the known limit below).
- **Calibrating fixes it**: a camera knocked 14 mm and 2° off its file (the world renders a moved
  copy of realsense_d435.toml, the camera node keeps the shipped one; `runtime run STACK
  --episodes 10 --seed 0`): 6/10 Panda (982 decisions an episode), 10/10 UR5e (165). After
  `runtime calibrate` (1.8 mm and 0.04° from where the camera is) and `params.calibration`:
  10/10 each, 13.1 decisions, the unperturbed rows' simulated time (docs/perception.md,
  "Calibration").

Known limits: a cube in a goal cell is never pushed (see above); `drop` is refused for the grid
world (it ends episodes only on decisions, so a lost message would stall it); a tower standing
just outside the success check's 15 mm is a state the high level never saw, and it may spend many
no-op decisions there before the cubes settle or time runs out (the decisions column shows it).
"""
