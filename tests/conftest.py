"""Checks every test gets: no MAVSDK instance outlives the test that made it.

A Mavsdk left to the garbage collector is destroyed by its `__del__` whenever a collection
happens to run, in whatever test and thread that is; MAVSDK's native destroy can then abort the
whole process (seen inside a pymunk callback of a later, unrelated test). So a test that leaks one
fails here, by name, and the instance is destroyed at a safe point.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator

import pytest


def _live_mavsdk() -> list[object]:
    mod = sys.modules.get("mavsdk.mavsdk")
    if mod is None:
        return []
    return [m for m in list(mod._live_instances) if getattr(m, "_handle", None)]


@pytest.fixture(autouse=True)
def _no_leaked_mavsdk() -> Iterator[None]:
    before = {id(m) for m in _live_mavsdk()}
    yield
    leaked = [m for m in _live_mavsdk() if id(m) not in before]
    for m in leaked:
        m.destroy()  # type: ignore[attr-defined]
    if leaked:
        pytest.fail(f"the test left {len(leaked)} Mavsdk instance(s) undestroyed "
                    "(call destroy() or the backend's close())", pytrace=False)
