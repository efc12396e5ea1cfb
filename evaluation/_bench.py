"""Helpers shared by the benchmark scripts: single-core child processes and peak memory."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

SINGLE_CORE_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}
RESULTS = Path(__file__).resolve().parent / "results"


def run_child(module_file: str, args: list[str]) -> dict:
    """Run ``python module_file --child ARGS`` on one core; return the JSON it prints last."""
    env = {**os.environ, **SINGLE_CORE_ENV}
    out = subprocess.run(
        [sys.executable, module_file, "--child", *args], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def peak_rss_mib() -> float:
    """Peak resident set size of this process [MiB] (Linux ru_maxrss is in KiB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def machine() -> str:
    """One line naming the machine the figures were measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, one thread per run"


def write_result(name: str, text: str) -> Path:
    """Write ``text`` to ``evaluation/results/NAME`` and print it; returns the path."""
    from radar_odom.atomic import write_text_atomic

    RESULTS.mkdir(exist_ok=True)
    path = write_text_atomic(RESULTS / name, text)
    print(text)
    return path
