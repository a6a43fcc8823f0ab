"""The guide's self-contained examples run as written."""
import re

from tests.helpers import REPO_ROOT as ROOT


def _block_after(path, heading: str) -> str:
    text = path.read_text()
    section = text[text.index(heading):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_fej_wrap_example_of_the_python_guide_runs():
    code = _block_after(ROOT / "docs" / "guide" / "python.md", "## FEJ factors in your own GTSAM code")
    namespace: dict = {}
    exec(compile(code, "python.md", "exec"), namespace)      # its asserts are the test
    assert namespace["fej"][0].shape == (3, 6)
