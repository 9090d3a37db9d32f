"""Print the pose-set analysis latencies for M = 30 (``--json PATH`` also writes them).

Run on one core: ``OMP_NUM_THREADS=1 python benchmarks/bench_analysis.py``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ambigrasp.perception.benchmark import run_analysis_benchmark


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="write {'figures': {...}} here")
    args = parser.parse_args()
    figures = run_analysis_benchmark(quick=args.quick, seed=args.seed)
    width = max(map(len, figures))
    for name, value in figures.items():
        print(f"{name:<{width}}  {value:10.4f}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"figures": figures}, indent=2) + "\n")


if __name__ == "__main__":
    main()
