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


#: A tiny VO study (2 runs of 1 s, FEJ and STANDARD): about 3 s.
TINY_VO = ["vo", "--runs", "2", "--duration", "1", "--variants", "fej,standard", "--workers", "1", "--seed", "3",
           "--no-progress"]
#: A tiny VINS study (2 runs of 1 s, KEEP with FEJ, N = 1, no references): about 1 s.
TINY_VINS = ["vins", "--runs", "2", "--duration", "1", "--policies", "keep", "--fej", "on", "--clones", "1",
             "--references", "none", "--no-progress"]


@pytest.fixture(scope="session")
def _tiny_results(tmp_path_factory):
    from fejgraph.cli.main import main

    root = tmp_path_factory.mktemp("tiny-results")
    assert main([*TINY_VO, "--out", str(root / "vo")]) == 0
    assert main([*TINY_VINS, "--out", str(root / "vins")]) == 0
    return root


@pytest.fixture
def tiny_results(_tiny_results, tmp_path):
    """``{"vo": DIR, "vins": DIR}``: fresh copies of a tiny VO and a tiny VINS results folder
    (made once per session by :data:`TINY_VO` / :data:`TINY_VINS`), free to damage."""
    import shutil

    out = {}
    for name in ("vo", "vins"):
        out[name] = tmp_path / name
        shutil.copytree(_tiny_results / name, out[name])
    return out
