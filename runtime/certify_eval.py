"""The evaluations a registry certifies, run on one unpacked agent folder: the certifier's worker.

    python -m agentpkg.runtime.certify_eval FOLDER --evaluator reach_pybullet --episodes 50 --seed 7 --json
    python -m agentpkg.runtime.certify_eval FOLDER --evaluator grid_standard_starts --json
    python -m agentpkg.runtime.certify_eval FOLDER --evaluator grid_arrange_starts --json

The registry (`registry_server.certify`) runs this as a subprocess on a package it has unpacked into
a private temporary folder, so the registry never imports the runtime; anyone can run it by hand to
see what the registry would measure. Evaluators (`manifests.evaluators`, run by `RUNNERS`):

- `reach_pybullet`: the agent drives the robot of its `[embodiment]` in PyBullet (240 Hz physics,
  40 Hz control, `runtime.robots.reach_eval`, as `runtime reach`) on `--episodes` fresh goals drawn
  uniformly in the stacking region from `--seed`; measures within_5mm, within_10mm, median_time_s.
- `grid_standard_starts`: a high-level agent, greedy, on every one of the 756 standard starts of the
  grid world (`runtime.tasks.stacking.grid`, 50-step limit); measures success_rate and plan_length_ratio
  (summed episode lengths over summed shortest-plan lengths, solved starts only). Deterministic:
  `--episodes` and `--seed` are not used (`--starts K` takes the first K, for quick checks).
- `grid_arrange_starts`: the same on every one of the 13,776 arrange starts (`grid.arrange_starts()`:
  84 table placements x 165 goals of every shape, less the 84 already solved); also reports
  success_rate per goal shape in the details.

What the package names is looked up, never opened as a path: the robot of its `[embodiment]` is
a plain name (the manifest rules refuse anything else) and only the robots agentpkg ships are
used (`shipped_robot`); a user's robot folders and robot files are never searched, so a package
cannot steer the evaluation to a file, nor be certified on a robot it supplied itself.

`--cpu-s` and `--memory-mb` set this process's own rlimits before anything of the package is read
(the registry passes its `certify_cpu_s` / `certify_memory_mb`). `--confine` (the registry passes
it) then confines the process with Landlock (`runtime.landlock`) to reading the package folder, the
installed code (the Python installation, the virtual environment, agentpkg's own packages, with
the shipped robot descriptions and pybullet_data) and the system libraries, and to writing only the
current folder (the registry makes it a private empty one, also HOME and TMPDIR); no TCP, no
signals to processes outside. Where the kernel has no Landlock that is said on stderr and the run
is confined by construction only (the lookups above, a scrubbed environment, a private cwd).

The JSON report is the only thing written to stdout (PyBullet's banner and any native chatter go
to stderr). A failure is one line on stderr and exit status 1, and with `--json` also a JSON
`{"evaluator", "revision", "failed": CODE, "robot"}` on stdout, CODE one of `FAILURES`: the
registry builds the certificate's reason from the code alone, never from text. A memory limit hit
is exit status 3.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

REVISION = 1  # bump when an evaluator's procedure changes: certificates record it
EXIT_ERROR = 1
EXIT_MEMORY = 3
MAX_OUTPUT_BYTES = 64 * 1024 * 1024


def _die_with_parent() -> None:
    """Linux: killed when the registry process that started it dies (a killed server leaves no evaluations)."""
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass  # not Linux: the registry's wall-clock deadline still ends it


def _limit(cpu_s: float | None, memory_mb: int | None) -> None:
    import resource

    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    resource.setrlimit(resource.RLIMIT_FSIZE, (MAX_OUTPUT_BYTES, MAX_OUTPUT_BYTES))  # stdout/stderr are files
    if cpu_s is not None:
        cpu = max(1, math.ceil(cpu_s))
        resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))  # SIGXCPU at the soft limit
    if memory_mb is not None:
        memory = memory_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (memory, memory))


class UnknownRobot(Exception):
    """The embodiment's robot is not one agentpkg ships: nothing else is ever looked up."""

    def __init__(self, robot: str):
        super().__init__(f"the agent's robot '{robot}' is not one agentpkg ships; certification runs on shipped "
                         "robots only")
        self.robot = robot


def shipped_robot(name: str):
    """The shipped robot `name` (runtime/robots/descriptions/<name>/robot.toml) and nothing else: no
    user folder, no path. `name` has passed the manifest's robot-name rule; checked again here."""
    from agentpkg.manifests.identifiers import REFERENCE_RE
    from agentpkg.runtime.robots import get_robot
    from agentpkg.runtime.robots.models import ROBOT_FILE, SHIPPED_DIR

    path = SHIPPED_DIR / name / ROBOT_FILE
    if not REFERENCE_RE.match(name) or not path.is_file():
        raise UnknownRobot(name)
    return get_robot(str(path))


def reach_pybullet(folder: Path, episodes: int, seed: int) -> dict:
    from agentpkg.manifests.errors import InterfaceMismatch
    from agentpkg.manifests.manifest import load_manifest
    from agentpkg.runtime.robots.reach_eval import evaluate_reach
    from agentpkg.runtime.robots.reach_policy import ReachPolicy

    manifest = load_manifest(folder / "agent.toml")
    if manifest.level != "low" or manifest.embodiment is None:
        raise InterfaceMismatch(f"{manifest.name} is a {manifest.level}-level agent without an embodiment; "
                                "reach_pybullet evaluates low-level reach agents")
    model = shipped_robot(manifest.embodiment.robot)
    if list(manifest.embodiment.joints) != list(model.arm_joints):
        raise InterfaceMismatch(f"{manifest.name}: joints {manifest.embodiment.joints} differ from the "
                                f"{model.name} model's {list(model.arm_joints)}")
    report = evaluate_reach(ReachPolicy.from_manifest(folder, manifest, model), model, episodes=episodes, seed=seed)
    metrics = {"within_5mm": report["within_5mm"], "within_10mm": report["within_10mm"]}
    if report["median_time_s"] is not None:  # no goal reached: there is no time to report
        metrics["median_time_s"] = report["median_time_s"]
    return {"robot": model.name, "episodes": report["episodes"], "metrics": metrics,
            "details": {"median_final_distance_m": report["median_final_distance_m"]}}


def grid_standard_starts(folder: Path, starts: int | None = None) -> dict:
    from agentpkg.runtime.tasks.stacking import grid

    return _grid_greedy(folder, "grid_standard_starts", grid.standard_starts()[:starts])[0]


def grid_arrange_starts(folder: Path, starts: int | None = None) -> dict:
    import numpy as np

    from agentpkg.runtime.tasks.stacking import grid

    chosen = grid.arrange_starts()[:starts]
    result, solved = _grid_greedy(folder, "grid_arrange_starts", chosen)
    shapes = np.array([grid.goal_shape(grid.goal_from_cells(s["goal_cells"])) for s in chosen])
    result["details"]["success_rate_by_shape"] = {shape: float(solved[shapes == shape].mean())
                                                  for shape in grid.SHAPES if (shapes == shape).any()}
    return result


def _grid_greedy(folder: Path, evaluator: str, chosen_starts: list[dict]):
    """Greedy episodes of the folder's high-level agent from every start, in lockstep (one policy call a
    step): the evaluator's report and which starts were solved."""
    import numpy as np

    from agentpkg.manifests.errors import InterfaceMismatch
    from agentpkg.manifests.manifest import load_manifest
    from agentpkg.manifests.policy_runner import PolicyRunner
    from agentpkg.runtime.tasks.stacking import grid
    from agentpkg.runtime.tasks.stacking.high_ports import ACTION, OCCUPANCY
    from agentpkg.runtime.tasks.stacking.planner import shared_planner

    manifest = load_manifest(folder / "agent.toml")
    inputs = manifest.input_ports
    if manifest.level != "high" or [p.type for p in inputs] != [OCCUPANCY.type] \
            or list(inputs[0].shape) != list(OCCUPANCY.shape) or manifest.action_port.n != ACTION.n:
        raise InterfaceMismatch(f"{manifest.name}: {evaluator} runs a high-level agent with one "
                                "occupancy_grid [3, 3, 3, 3] input and a discrete action of 29")
    policy = PolicyRunner(manifest, (folder / manifest.policy.file).read_bytes())
    port = inputs[0].name
    states = [grid.state_from_options(s) for s in chosen_starts]
    planner = shared_planner()
    optimum = np.array([planner.distance(s) for s in states], dtype=np.float64)
    lengths = np.zeros(len(states), dtype=np.int64)
    solved = np.zeros(len(states), dtype=bool)
    active = list(range(len(states)))
    for _ in range(grid.MAX_STEPS):  # every start stepped in lockstep: one policy call per step
        if not active:
            break
        obs = np.stack([grid.observation_of(states[i]) for i in active])
        actions = np.asarray(policy.act_batch({port: obs})).reshape(len(active), -1)[:, 0]
        still = []
        for i, action in zip(active, actions):
            if not 0 <= int(action) < grid.N_ACTIONS:
                raise InterfaceMismatch(f"{manifest.name} chose action {int(action)}, outside 0..{grid.N_ACTIONS - 1}")
            states[i], _, done, _ = grid.transition(states[i], int(action))
            lengths[i] += 1
            solved[i] |= done
            if not done:
                still.append(i)
        active = still
    metrics = {"success_rate": float(solved.mean())}
    if solved.any():
        metrics["plan_length_ratio"] = float(lengths[solved].sum() / optimum[solved].sum())
    return {"robot": None, "episodes": len(states), "metrics": metrics,
            "details": {"solved": int(solved.sum())}}, solved


def _reach(args: argparse.Namespace) -> dict:
    return {**reach_pybullet(args.folder, args.episodes, args.seed), "seed": args.seed}


def _grid(run):
    def evaluate(args: argparse.Namespace) -> dict:
        return {**run(args.folder, args.starts), "seed": None}
    return evaluate


# Each evaluator of `manifests.evaluators` (its metrics and what they mean) and the run that measures it
RUNNERS = {"reach_pybullet": _reach, "grid_standard_starts": _grid(grid_standard_starts),
           "grid_arrange_starts": _grid(grid_arrange_starts)}
# what a failure is reported as (the registry's certificate says it in its own words, by code)
FAILURES = ("invalid_manifest", "unknown_robot", "interface_mismatch", "invalid_policy", "error")


def failure_code(error: Exception) -> str:
    from agentpkg.manifests.errors import InterfaceMismatch, ManifestError, VerificationError

    if isinstance(error, UnknownRobot):
        return "unknown_robot"
    if isinstance(error, InterfaceMismatch):
        return "interface_mismatch"
    if isinstance(error, ManifestError):
        return "invalid_manifest"
    if isinstance(error, VerificationError):
        return "invalid_policy"
    return "error"


def confine_to(folder: Path, work: Path) -> int:
    """Landlock: read the package `folder`, the installed code and the system libraries; write `work`
    only (see the module docstring). Returns the Landlock ABI used, 0 where there is none."""
    import importlib.util

    from agentpkg.runtime.landlock import confine

    code = {Path(sys.prefix), Path(sys.base_prefix), Path(sys.exec_prefix), Path(sys.base_exec_prefix)}
    code |= {Path(entry) for entry in sys.path if entry and os.path.isabs(entry)}
    for package in ("agentpkg", "agentpkg.manifests", "agentpkg.runtime", "agentpkg.client"):  # an editable install maps them
        spec = importlib.util.find_spec(package)
        code |= {Path(p) for p in (spec.submodule_search_locations or [])} if spec is not None else set()
    system = [Path(p) for p in ("/usr/lib", "/usr/lib64", "/lib", "/lib64", "/usr/local/lib", "/etc/ld.so.cache",
                                "/usr/share/locale", "/dev/urandom", "/proc/cpuinfo", "/proc/meminfo",
                                "/sys/devices", "/sys/bus/pci", "/sys/fs/cgroup")]
    own = [Path(f"/proc/{os.getpid()}")]  # this process's own /proc entry only: never the registry's environ
    return confine(read=[folder, *sorted(code), *system, *own], write=[work, Path("/dev/null")])


def main(argv: list[str] | None = None) -> int:
    # metadata only: nothing of a package is read yet
    from agentpkg.manifests.evaluators import EVALUATORS

    parser = argparse.ArgumentParser(prog="python -m agentpkg.runtime.certify_eval", description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="an unpacked agent folder")
    parser.add_argument("--evaluator", required=True, choices=[name for name in EVALUATORS if name in RUNNERS])
    parser.add_argument("--episodes", type=int, default=50, help="reach goals (reach_pybullet)")
    parser.add_argument("--seed", type=int, default=0, help="seeds the reach goals (reach_pybullet)")
    parser.add_argument("--starts", type=int, default=None, help="only the first K grid starts (quick checks)")
    parser.add_argument("--cpu-s", type=float, default=None, help="RLIMIT_CPU for this process")
    parser.add_argument("--memory-mb", type=int, default=None, help="RLIMIT_AS for this process")
    parser.add_argument("--json", action="store_true", help="print the report (or the failure) as JSON")
    parser.add_argument("--confine", action="store_true",
                        help="Landlock: read only the package, the installed code and system libraries; write only "
                             "the current folder (what the registry runs)")
    args = parser.parse_args(argv)
    if args.cpu_s is not None:  # started by a registry (which always passes its limits)
        _die_with_parent()
    _limit(args.cpu_s, args.memory_mb)
    if not 1 <= args.episodes <= 100_000 or not 0 <= args.seed < 2**63 or (args.starts is not None and args.starts < 1):
        print("error: --episodes is 1..100000, --seed 0..2**63-1, --starts at least 1", file=sys.stderr)
        return EXIT_ERROR
    if args.confine and not confine_to(args.folder.resolve(), Path.cwd()):
        print("note: this kernel has no Landlock: the evaluation is confined by construction only", file=sys.stderr)
    # native libraries (PyBullet's banner) print to fd 1: it stays the report's alone
    report_fd = os.dup(1)
    os.dup2(2, 1)
    from agentpkg.manifests.errors import AgentpkgError

    try:
        result = RUNNERS[args.evaluator](args)
    except MemoryError:
        return EXIT_MEMORY
    except (AgentpkgError, UnknownRobot) as error:
        print(f"error: {getattr(error, 'message', error)}", file=sys.stderr)
        if args.json:
            failure = {"evaluator": args.evaluator, "revision": REVISION, "failed": failure_code(error),
                       "robot": getattr(error, "robot", None)}
            os.write(report_fd, (json.dumps(failure) + "\n").encode())
        return EXIT_ERROR
    result = {"evaluator": args.evaluator, "revision": REVISION, **result}
    sys.stdout.flush()
    os.write(report_fd, (json.dumps(result) + "\n").encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
