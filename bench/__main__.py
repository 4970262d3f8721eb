"""`make bench`: runs every `bench/bench_*.py` module's `run()` and prints one line per result.

`python -m bench pack registry` runs only the modules whose names contain those words.
"""
from __future__ import annotations

import importlib
import pkgutil
import sys
import traceback

import bench


def main(argv: list[str]) -> int:
    names = sorted(m.name for m in pkgutil.iter_modules(bench.__path__) if m.name.startswith("bench_"))
    if argv:
        names = [n for n in names if any(word in n for word in argv)]
    failed = 0
    for name in names:
        module = importlib.import_module(f"bench.{name}")
        print(f"# {name}: {(module.__doc__ or '').strip().splitlines()[0]}", flush=True)
        try:
            for result in module.run():
                print(result.line(), flush=True)
        except Exception:  # a broken benchmark must not hide the others
            failed += 1
            traceback.print_exc()
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
