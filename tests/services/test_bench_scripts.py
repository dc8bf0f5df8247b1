"""The benchmarks start as `make bench` starts them (`python bench/bench_X.py`, so bench/ is the
first entry of Python's path): every script imports and parses its options, and the quick
ones run at their smallest size and print their JSON object. The figures themselves are
`make bench`'s (under the shared lock), not asserted here."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "bench"
SCRIPTS = sorted(BENCH.glob("*.py"))
# the smallest run of the benches that take a few seconds at it (bus: a SITL walk, can: the
# transports at the required rate, px4_walk: a flight; those only start here)
QUICK = {
    "bench_dae.py": ["--seconds", "0.05", "--batch", "2", "--batch-steps", "5",
                     "--numpy-steps", "5"],
    "bench_gait.py": ["--steps", "1"],
    "bench_estimator.py": ["--duration", "1"],
}


def _run(script: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True,
                          timeout=300, cwd=str(ROOT))


def test_every_bench_is_named_so_it_cannot_shadow_a_package():
    assert SCRIPTS, "no benchmarks found"
    for s in SCRIPTS:
        assert s.stem.startswith("bench_"), f"{s.name}: name benches bench_*.py"
    assert (ROOT / "Makefile").read_text().count("bench/bench_*.py") == 1


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_bench_starts_as_make_bench_runs_it(script):
    r = _run(script, "--help")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "--json" in r.stdout


@pytest.mark.parametrize("name", sorted(QUICK))
def test_quick_bench_prints_its_json(name):
    r = _run(BENCH / name, "--json", *QUICK[name])
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert isinstance(out, dict) and out
