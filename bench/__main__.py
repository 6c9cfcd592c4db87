"""Run every benchmark under bench/ and print their tables (`make bench`)."""

import importlib
import pkgutil
import sys
from pathlib import Path


def main() -> int:
    here = Path(__file__).parent
    names = sorted(m.name for m in pkgutil.iter_modules([str(here)]) if m.name.startswith("bench_"))
    only = sys.argv[1:]
    for name in names:
        if only and name not in only:
            continue
        mod = importlib.import_module(f"bench.{name}")
        print(f"\n## {name}\n", flush=True)
        mod.main()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
