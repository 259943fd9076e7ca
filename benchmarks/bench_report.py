"""Report benchmark: `srfm report` on a 100-run study (2 controllers x 50 deltas, 20 s runs).

    python benchmarks/bench_report.py
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

STUDY = """
[study]
name = "bench100"
[uncertainty]
delta = { start = -0.2, stop = 0.2, num = 50 }
[controllers.nmpc]
kind = "nmpc_lqr"
lqr = false
[controllers.smc]
kind = "smc_lqr"
lqr = false
"""


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        study = Path(tmp) / "bench100.toml"
        study.write_text(STUDY)
        res = Path(tmp) / "results"
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "srfm_cli", "run", str(study), "--results", str(res), "-q"], check=True)
        print(f"built the 100-run store in {time.perf_counter() - t:.1f} s")
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "srfm_cli", "report", str(res / "bench100"), "-q"], check=True)
        print(f"srfm report on 100 runs: {time.perf_counter() - t:.1f} s wall (start-up included)")


if __name__ == "__main__":
    main()
