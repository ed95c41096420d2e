"""Run every benchmark in bench/ one after another; each writes its own JSON under --out."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

BENCHES = (
    "bench_setpoint_stream.py",
    "bench_lockstep.py",
    "bench_frame_age.py",
    "bench_instruction.py",
    "bench_retrieval.py",
    "bench_planner.py",
    "bench_closed_loop.py",
    "bench_supervisor.py",
    "bench_geofence.py",
    "bench_operator.py",
    "bench_tello.py",
    "bench_engine.py",
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("out/bench"))
    parser.add_argument("--only", nargs="*", default=None, help="benchmark file names to run")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    here = Path(__file__).parent
    failures = 0
    for name in args.only or BENCHES:
        json_path = args.out / (Path(name).stem + ".json")
        print(f"\n=== {name} ===", flush=True)
        code = subprocess.call([sys.executable, str(here / name), "--json", str(json_path)])
        failures += code != 0
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
