"""Fixtures shared by several test modules."""
import pytest

from fejgraph.errors import UnderconstrainedError


@pytest.fixture
def breaking_at():
    """``breaking_at(cls, frame)``: a subclass of the back end ``cls`` whose ``step`` raises
    ``UnderconstrainedError("synthetic")`` at ``frame`` and runs as ``cls`` otherwise."""

    def make(cls, frame: int):
        class Breaks(cls):
            def step(self, k, *args):
                if k == frame:
                    raise UnderconstrainedError("synthetic")
                return super().step(k, *args)

        return Breaks

    return make
