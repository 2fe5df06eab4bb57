"""The linters as configured in pyproject.toml: `ruff check` on the code, `mypy` on the package.

Skipped where a linter is not installed (pip install -e ".[dev]"), but never in CI (CI=true),
where the test extra installs both.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest

from conftest import IN_CI, ROOT

RUFF_PATHS = [name for name in ("artic_est", "tests", "benchmarks", "examples") if (ROOT / name).is_dir()]


def _run(tool: str, *args: str) -> subprocess.CompletedProcess[str]:
    """`python -m tool args` from the repo root (so that pyproject.toml's settings apply)."""
    if importlib.util.find_spec(tool) is None:
        reason = f"{tool} is not installed; pip install -e '.[dev]'"
        if IN_CI:
            pytest.fail(f"CI=true: {reason}")
        pytest.skip(reason)
    return subprocess.run([sys.executable, "-m", tool, *args], cwd=ROOT, capture_output=True, text=True, timeout=280)


@pytest.mark.timeout(300)
def test_ruff_check_is_clean() -> None:
    result = _run("ruff", "check", "--no-fix", "--output-format", "concise", *RUFF_PATHS)
    assert result.returncode == 0, f"ruff check {' '.join(RUFF_PATHS)}:\n{result.stdout}{result.stderr}"


@pytest.mark.timeout(300)
def test_mypy_is_clean() -> None:
    result = _run("mypy")  # [tool.mypy] names the package
    assert result.returncode == 0, f"mypy:\n{result.stdout}{result.stderr}"
