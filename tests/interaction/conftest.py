"""The real loop for interaction tests: router + three axis workers as processes on a free port (a plant per
run), from :class:`marble.tools.experiment.Loop`; every process is stopped when the test ends."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from marble.tools.experiment import Loop


@pytest.fixture
def start_loop(tmp_path) -> Iterator[Callable[..., Loop]]:
    loops: list[Loop] = []

    def start(**kwargs: object) -> Loop:
        loop = Loop(tmp_path / f"logs{len(loops)}", **kwargs)  # type: ignore[arg-type]
        loops.append(loop)
        loop.start()
        return loop

    yield start
    for loop in loops:
        loop.close()
