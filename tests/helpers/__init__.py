"""Helpers shared by several test modules (imported as ``tests.helpers.<module>``; tests never import
each other). Fixtures live in ``tests/conftest.py``."""
from pathlib import Path

#: The repository's root folder (README.md, docs/, notebooks/, .ci/).
REPO_ROOT = Path(__file__).resolve().parents[2]
