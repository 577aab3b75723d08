"""Seconds per meta-iteration on 1 process, on 2 processes (jax.distributed on localhost), and on
1 process with 2 XLA host devices, measured in one run of this script.

    python benchmarks/scaling.py                          # point-shaped and the half cheetah
    python benchmarks/scaling.py --envs point-shaped --iterations 40 --json scaling.json

Each layout trains the env's NoRML preset (evaluation off) through `norml train`; the time per
iteration is the median of `time_per_iteration` over the chunks after the first (which
compiles). The layouts share this machine's cores: on a 2-core machine, 2 processes or 2 host
devices cannot be faster than the cores allow, so the ratio shows the overhead of the
collectives and of splitting the batch, not the speed-up of 2 machines.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LAYOUTS = ("1 process", "2 processes", "2 host devices")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _train(env: str, iterations: int, per_call: int, layout: str, out: Path) -> float:
    args = [sys.executable, "-m", "norml.cli", "train", "--env", env, "--algo", "norml", "--quiet"]
    args += ["--iterations", str(iterations), "--iterations-per-call", str(per_call), "--eval-every", "0"]
    args += ["--checkpoint-every", "0", "--out", str(out)]
    environ = {**os.environ, "NORML_COMPILATION_CACHE": "off"}
    environ.pop("XLA_FLAGS", None)
    if layout == "2 host devices":
        environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
    if layout == "2 processes":
        flags = ["--coordinator", f"localhost:{_free_port()}", "--num-processes", "2"]
        procs = [
            subprocess.Popen([*args, *flags, "--process-id", str(i)], env=environ, stderr=subprocess.PIPE, text=True)
            for i in range(2)
        ]
        for p in procs:
            _, err = p.communicate()
            if p.returncode:
                raise SystemExit(f"{layout} on {env} failed:\n{err[-2000:]}")
    else:
        done = subprocess.run(args, env=environ, capture_output=True, text=True, check=False)
        if done.returncode:
            raise SystemExit(f"{layout} on {env} failed:\n{done.stderr[-2000:]}")
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    return statistics.median(r["time_per_iteration"] for r in rows[per_call:])  # after the compiling chunk


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", default="point-shaped,halfcheetah-motor")
    parser.add_argument("--iterations", type=int, default=0, help="per layout (default: 30 point, 6 cheetah)")
    parser.add_argument("--json", help="also write the rows here")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for env in args.envs.split(","):
            iterations = args.iterations or (6 if "cheetah" in env else 30)
            per_call = max(1, iterations // 3)
            seconds = {
                layout: _train(env, iterations, per_call, layout, Path(tmp) / f"{env}-{i}")
                for i, layout in enumerate(LAYOUTS)
            }
            base = seconds["1 process"]
            for layout in LAYOUTS:
                rows.append(
                    {
                        "env": env,
                        "layout": layout,
                        "seconds_per_iteration": round(seconds[layout], 4),
                        "vs_1_process": round(seconds[layout] / base, 3),
                    }
                )
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, {time.strftime('%Y-%m-%d')}")
    print(f"{'env':<20} {'layout':<16} {'s/iteration':>12} {'vs 1 process':>13}")
    for r in rows:
        print(f"{r['env']:<20} {r['layout']:<16} {r['seconds_per_iteration']:>12.4f} {r['vs_1_process']:>13.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
