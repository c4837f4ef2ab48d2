"""`make bench`: every benchmark in turn, each printing ratios measured side by side in one run.

    python bench/run_all.py [name ...]     names: io sim collect ray skill policy viz (default: all present)
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent
BENCHES = ["io", "sim", "collect", "ray", "skill", "policy", "viz"]


def main() -> int:
    names = sys.argv[1:] or BENCHES
    failed = []
    for name in names:
        script = HERE / f"bench_{name}.py"
        if not script.exists():
            continue
        print(f"\n== bench {name} ==", flush=True)
        started = time.time()
        if subprocess.run([sys.executable, str(script)]).returncode != 0:
            failed.append(name)
        print(f"({time.time() - started:.0f} s)", flush=True)
    if failed:
        print(f"failed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
