"""`artic-est preview`: bad input refused in one line (exit 2) before a model is read or a MeshCat server started."""

from __future__ import annotations

import pytest

from artic_est.cli import main


@pytest.mark.parametrize(("flags", "named"), [(["--sweep-s", "0"], "--sweep-s"), (["--seconds", "-1"], "--seconds")], ids=["sweep", "hold"])
def test_bad_durations_are_refused_before_the_model_is_read(tmp_path, capsys, flags: list[str], named: str) -> None:
    """The config does not exist: an error about it would mean the model was read before the durations were checked."""
    assert main(["preview", "--config", str(tmp_path / "absent.yaml"), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and named in err[0] and "absent.yaml" not in err[0], err


def test_a_bad_zmq_url_names_the_flag(capsys) -> None:
    assert main(["preview", "--plugin", "index_finger", "--zmq-url", "nowhere"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --zmq-url") and "nowhere" in err[0], err
    assert "MeshCat:" not in captured.out  # no scene was opened
