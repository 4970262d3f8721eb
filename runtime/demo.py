"""`make demo`: publish the shipped agents to the embedded registry, then run a stack on the demo trials.

    python -m agentpkg.runtime.demo STACK.toml     # `make demo` passes the Makefile's DEMO_STACK

Which stack (and so which arm) is the Makefile's choice, not this module's: no robot is named here.

Publishing is idempotent (identical bytes are a no-op), so a second `make demo` only runs the
stack. The report and GIF go to `out/`; the command prints where they are.
"""
from __future__ import annotations

import sys
from pathlib import Path

from agentpkg.client.cli.errors import run_app
from agentpkg.client.cli.output import console
from agentpkg.client.registry import open_registry
from agentpkg.runtime import session
from agentpkg.runtime.cli.run import run_loaded
from agentpkg.runtime.report import summary_table, write_report
from agentpkg.runtime.trials import trials_from_file

ROOT = Path(__file__).resolve().parent.parent
# the high levels (tower; arrange, learned from reward) and every shipped reach agent (one per shipped arm)
AGENTS = ["high_stacking", "high_arrange",
          *sorted(p.parent.name for p in (ROOT / "agents").glob("low_reach_*/agent.toml"))]
TRIALS = ROOT / "examples" / "demo_trials.toml"
OUT = ROOT / "out"


def publish_shipped_agents() -> None:
    with open_registry() as registry:
        console.print(f"registry: {registry.location} (embedded)")
        for name in AGENTS:
            result = registry.publish(ROOT / "agents" / name)
            state = "published" if result.created else "already published"
            console.print(f"  {state}: {result.name} {result.version}  sha256 {result.sha256[:16]}...")


def demo(stack: Path) -> None:
    publish_shipped_agents()
    loaded = session.load(stack)
    session.check(loaded)
    console.print(f"check: {stack} fits together; running {TRIALS.relative_to(ROOT)}")
    OUT.mkdir(exist_ok=True)
    report = run_loaded(loaded, trials_from_file(TRIALS), seed=0, gif=OUT / "demo.gif")
    write_report(report, OUT / "demo_report.json")
    console.print(summary_table(report))
    console.print(f"report: {OUT / 'demo_report.json'}")
    console.print(f"gif:    {OUT / 'demo.gif'} ({report.get('gif', {}).get('frames', 0)} frames)")


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m agentpkg.runtime.demo STACK.toml   (`make demo` passes the Makefile's DEMO_STACK)", file=sys.stderr)
        sys.exit(2)
    run_app(lambda standalone_mode=False: demo(Path(args[0])))


if __name__ == "__main__":
    main()
    sys.exit(0)
