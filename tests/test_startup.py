"""A fast start: `import artic_est` and `artic-est --help` load no heavy module and change no environment variable."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

import artic_est

from conftest import ROOT

HEAVY = ("pinocchio", "scipy", "numba", "meshcat", "matplotlib")
COMMANDS = ("check", "simulate", "track", "preview", "plot", "calibrate")


def run_python(code: str) -> subprocess.CompletedProcess:
    """`python -c code` from the repo root with a clean environment (PATH only)."""
    env = {"PATH": os.environ.get("PATH", "")}
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)


def test_import_leaves_the_environment_unchanged():
    result = run_python(
        "import json, os; before = dict(os.environ); import artic_est; after = dict(os.environ)\n"
        "print(json.dumps(sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))))"
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout) == []


def test_import_and_help_load_no_heavy_module():
    result = run_python(
        "import contextlib, io, json, sys\n"
        "import artic_est\n"
        "from artic_est.cli import build_parser, main\n"
        "build_parser()\n"
        f"for argv in [['--help']] + [[c, '--help'] for c in {COMMANDS!r}]:\n"
        "    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "        main(argv)\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})))"
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout) == []


def test_cli_runs_with_single_threaded_blas():
    result = run_python(
        "import contextlib, io, os\n"
        "from artic_est.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "    main(['--help'])\n"
        "print(os.environ.get('OPENBLAS_NUM_THREADS'))"
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "1"


@pytest.mark.parametrize("argv", [[]] + [[c] for c in COMMANDS], ids=["artic-est", *COMMANDS])
def test_help_prints_the_usage(argv):
    result = run_python(f"import sys; sys.argv = ['artic-est'] + {argv + ['--help']!r}\nfrom artic_est.cli import main; main()")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"usage: artic-est {' '.join(argv)}".rstrip())


def test_every_public_name_loads_on_use():
    assert set(artic_est.__all__) <= set(dir(artic_est))
    for name in artic_est.__all__:
        assert getattr(artic_est, name).__name__ == name
    with pytest.raises(AttributeError):
        artic_est.no_such_name  # noqa: B018
