"""Run every benchmark in this folder, each in a fresh interpreter (`make bench`).

A fresh process per benchmark keeps pythonfmu's process-wide state (one embedded
interpreter, FMUs kept loaded until exit) from leaking from one measurement into the next.
"""

import subprocess
import sys
from pathlib import Path

failed = []
for script in sorted(Path(__file__).parent.glob("bench_*.py")):
    print(f"=== {script.name}", flush=True)
    if subprocess.run([sys.executable, str(script)]).returncode != 0:
        failed.append(script.name)
if failed:
    sys.exit(f"benchmarks failed: {', '.join(failed)}")
