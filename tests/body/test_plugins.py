"""The reference plugins (body/plugins.py): the names installed, each a loadable model, a bad name refused with the list
(by the commands, naming --plugin)."""

from __future__ import annotations

import pytest

from artic_est.body.model import MarkerModel
from artic_est.body.plugins import plugin_config_path, plugin_names
from artic_est.cli import main
from artic_est.errors import ConfigError

from conftest import ROOT


def test_the_names_are_the_folders_holding_a_model_yaml():
    names = plugin_names()
    assert names == sorted(p.name for p in (ROOT / "plugins").iterdir() if (p / "model.yaml").is_file())
    assert {"index_finger", "hand"} <= set(names)


@pytest.mark.parametrize("name", plugin_names())
def test_each_plugin_loads_as_a_model(name):
    assert plugin_config_path(name) == ROOT / "plugins" / name / "model.yaml"
    model = MarkerModel.from_plugin(name)
    assert model.n_markers > 0 and len(model.joint_names) > 0


def test_a_bad_name_is_refused_with_the_list():
    with pytest.raises(ConfigError) as error:
        plugin_config_path("index_fingr")
    message = str(error.value)
    assert message == f"name: 'index_fingr' is not a plugin; valid plugins: {plugin_names()}"


@pytest.mark.parametrize(
    "command", [["check"], ["simulate", "--out", "{tmp}/t.npz"], ["batch", "--markers", "{tmp}/*.c3d", "--out-dir", "{tmp}/out"]]
)
def test_the_commands_name_the_plugin_flag(tmp_path, capsys, command):
    argv = [arg.format(tmp=tmp_path) for arg in command]
    assert main([*argv, "--plugin", "index_fingr"]) == 2
    error = capsys.readouterr().err.splitlines()[-1]  # after a first run's "compiling" notice
    assert error == f"error: --plugin: 'index_fingr' is not a plugin; valid plugins: {plugin_names()}"
    assert list(tmp_path.iterdir()) == []
