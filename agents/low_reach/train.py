"""Train the reach agent of any described arm: SB3 PPO on the batched kinematic simulation, ONNX
export, evaluation in PyBullet physics, the agent folder and its card.

    python -m agentpkg.agents.low_reach.train --robot NAME                   # a shipped or user robot, by name
    python -m agentpkg.agents.low_reach.train --robot ./my_arm/robot.toml    # a robot file
    python -m agentpkg.agents.low_reach.train --robot NAME --config seed     # the seed's Table 3
    python -m agentpkg.agents.low_reach.train --robot NAME --out /tmp/x --steps 100000
    python -m agentpkg.agents.low_reach.train --robot NAME --name my_reach --version 0.1.0 --author "A. Person" --license MIT

One recipe for every arm: nothing here or in `agents.common_reach` depends on which arm it is.
Everything robot-specific (URDF, joints, limits, TCP, ready pose, workspace) comes from the robot
description; the hyperparameters are the same for all arms. Arms with 6 or 7 revolute joints are
accepted (the observation/action layout and the default network were sized for those); others
are refused with a message before anything is trained.

A shipped robot's agent goes to `agents/low_reach_<name>/` by default; a robot from a file or a
user folder to `./low_reach_<name>/` (`--out` overrides both). The manifest's name, version,
authors and license are the recipe's (`low_reach_<robot>`, the recipe version, "agentpkg",
Apache-2.0) unless `--name`, `--version`, `--author` (repeatable) or `--license` say otherwise; they are
checked before anything is trained. PPO's update runs on `--threads` cores (default: every core
this process may use; `--threads 1` is SB3's update exactly).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agentpkg.manifests.errors import AgentpkgError, ConfigError

AGENTS = Path(__file__).resolve().parent.parent
DOF_RANGE = (6, 7)
REVOLUTE = {"revolute", "continuous"}


def resolve_robot(spec: str, robots_dir: Path | None = None):
    """The validated `RobotModel` for a robot name (shipped folder, then user folders) or file."""
    from agentpkg.runtime.robots import get_robot

    return get_robot(spec, robots_dir)


def is_shipped(model) -> bool:
    from agentpkg.runtime.robots.models import SHIPPED_DIR

    return model.source is not None and model.source.resolve().is_relative_to(SHIPPED_DIR.resolve())


def check_trainable(model) -> None:
    """Refuses arms the recipe was not made for, naming what is wrong."""
    kinds = {j.name: j.kind for j in model.chain.joints if j.moves}
    problems = []
    if not DOF_RANGE[0] <= model.dof <= DOF_RANGE[1]:
        problems.append(f"it has {model.dof} arm joints; the reach recipe trains arms with "
                        f"{DOF_RANGE[0]} or {DOF_RANGE[1]}")
    other = [f"{name} ({kind})" for name, kind in kinds.items() if kind not in REVOLUTE]
    if other:
        problems.append(f"not every arm joint is revolute: {', '.join(other)}")
    if problems:
        raise ConfigError(f"Robot '{model.name}' cannot be trained with the reach recipe.", problems=problems,
                          hint="The recipe's observation layout, action scaling and network are sized for 6- or "
                               "7-joint revolute arms; use the IK module (`--low ik`) for other arms.")


def default_out(model) -> Path:
    folder = f"low_reach_{model.name}"
    return AGENTS / folder if is_shipped(model) else Path.cwd() / folder


def parser(robot: str | None = None) -> argparse.ArgumentParser:
    what = f"the {robot} reach agent" if robot else "a reach agent for any described arm"
    ap = argparse.ArgumentParser(prog="python -m agentpkg.agents.low_reach.train", description=f"Train {what} with PPO.")
    from agentpkg.agents.common_reach import CONFIGS

    if robot is None:
        ap.add_argument("--robot", required=True, help="robot name (shipped or in a user folder) or a robot.toml path")
        ap.add_argument("--robots", type=Path, default=None, help="an extra folder of robot descriptions")
    ap.add_argument("--config", choices=sorted(CONFIGS), default="default")
    ap.add_argument("--steps", type=int, default=None, help="total environment steps (overrides the config)")
    ap.add_argument("--envs", type=int, default=None, help="parallel envs (overrides the config)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="the agent folder to write")
    ap.add_argument("--no-physics-eval", action="store_true", help="skip the PyBullet evaluation")
    ap.add_argument("--physics-episodes", type=int, default=200)
    ap.add_argument("--threads", type=int, default=None,
                    help="threads for PPO's update, one gradient shard each (default: the cores this process may use)")
    ap.add_argument("--name", default=None, help="the agent's name (default: low_reach_<robot>)")
    ap.add_argument("--version", default=None, help="the agent's semantic version (default: the recipe's)")
    ap.add_argument("--author", action="append", default=None, help="an author (repeat for several; default: agentpkg)")
    ap.add_argument("--license", default=None, help="an SPDX license id or short text (default: Apache-2.0)")
    return ap


def package_identity(args: argparse.Namespace) -> dict:
    """The manifest fields the flags set, validated as the manifest validates them (ConfigError naming the flag)."""
    from agentpkg.manifests.identifiers import check_agent_name, check_short_text
    from agentpkg.manifests.semver import version_problem

    given = {}
    try:
        if args.name is not None:
            given["name"] = check_agent_name(args.name, "--name")
        if args.version is not None:
            problem = version_problem(args.version)
            if problem is not None:
                raise ValueError(f"--version: {problem}")
            given["version"] = args.version
        if args.author is not None:
            given["authors"] = [check_short_text(a, "--author") for a in args.author]
        if args.license is not None:
            given["license"] = check_short_text(args.license, "--license")
    except ValueError as exc:
        raise ConfigError(str(exc), hint="The flags become the agent's manifest fields (docs/manifest.md); "
                                         "fix the value and run the recipe again.") from None
    return given


def run(argv: list[str] | None = None, robot: str | None = None, log=print) -> Path:
    """Parses `argv`, trains, evaluates and writes the agent folder; returns it. `robot` fixes
    the robot (the per-robot aliases); otherwise `--robot` names it."""
    args = parser(robot).parse_args(argv)
    model = resolve_robot(robot or args.robot, getattr(args, "robots", None))
    check_trainable(model)
    if args.steps is not None and args.steps <= 0:
        raise ConfigError(f"--steps must be positive, not {args.steps}")
    if args.envs is not None and args.envs <= 0:
        raise ConfigError(f"--envs must be positive, not {args.envs}")
    if args.threads is not None and args.threads <= 0:
        raise ConfigError(f"--threads must be positive, not {args.threads}")
    package = package_identity(args)

    from agentpkg.agents.common_reach import CONFIGS, default_threads, train
    from agentpkg.agents.low_reach.card import folder_text, write_card

    cfg = CONFIGS[args.config]()
    if args.steps is not None:
        cfg.total_steps = args.steps
    if args.envs is not None:
        cfg.n_envs = args.envs
        cfg.batch_size = min(cfg.batch_size, cfg.n_envs * cfg.n_steps)
    out = args.out or default_out(model)
    train(model, cfg, out, seed=args.seed, log=log, threads=args.threads or default_threads(), package=package)
    if not args.no_physics_eval:
        from agentpkg.runtime.robots.reach_eval import evaluate_agent_folder

        evaluate_agent_folder(out, episodes=args.physics_episodes, seed=args.seed, log=log, model=model)
    write_card(out)
    log(f"wrote {folder_text(out)}")
    return out


def main(argv: list[str] | None = None, robot: str | None = None) -> None:
    """The command line; errors are printed as messages (no traceback) with exit status 2."""
    try:
        run(argv, robot)
    except AgentpkgError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
