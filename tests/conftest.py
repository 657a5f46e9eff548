"""Shared fixtures: the default system and short simulations, each run once per session."""

from __future__ import annotations

import functools
from pathlib import Path

import pytest

from toolchain.sim import scenario, simulate
from toolchain.system import load_system

REPO = Path(__file__).resolve().parents[1]
SHARED_REAL = REPO.parent / "shared" / "datasets" / "real"
DURATION = 12.0  # s: attacks run from 4 s to 8 s by default


@pytest.fixture(scope="session")
def system():
    return load_system("dc_motor")


@functools.lru_cache(maxsize=None)
def _run(name: str, seed: int, duration: float):
    return simulate(load_system("dc_motor"), scenario(name, duration), duration, seed)


@pytest.fixture(scope="session")
def run():
    """run(name, seed=7, duration=DURATION) -> SimulationResult, cached across tests."""
    return lambda name, seed=7, duration=DURATION: _run(name, seed, duration)


def real_data(*parts: str) -> Path:
    """A file of ../shared/datasets/real, or a visible skip where that folder is absent."""
    path = SHARED_REAL.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real dataset not available here: {path}")
    return path


# The files that take the longest (pytest --durations=0 on two workers), longest first. make test
# hands files to its two workers in collection order (--no-loadscope-reorder): started first, the
# long ones do not leave one worker finishing alone while the other waits.
LONGEST_FILES = ("test_pipeline.py", "test_lane_keeping.py", "test_calibrate_rate.py", "test_calibrate_evidence.py",
                 "test_localize.py", "test_calibrate.py", "test_assess.py", "test_codegen.py", "test_bus_timing.py",
                 "test_package.py", "test_detection_only.py")


def pytest_collection_modifyitems(items):
    def rank(item) -> int:
        name = item.path.name
        return LONGEST_FILES.index(name) if name in LONGEST_FILES else len(LONGEST_FILES)

    items.sort(key=rank)  # stable: each file's tests keep their order
