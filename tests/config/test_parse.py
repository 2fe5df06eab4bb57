"""parse_config (config/parse.py), through load_config: every documented config mistake gives one line naming the file,
the key and the fix; a calibrated YAML's edited covariance too."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from artic_est.body.model import MarkerModel
from artic_est.cli import main
from artic_est.config import load_config
from artic_est.errors import ConfigError
from artic_est.files.angles import write_calibrated_yaml

from conftest import INDEX_FINGER, INDEX_FINGER_URDF


def _write(tmp_path: Path, data: dict | str) -> Path:
    path = tmp_path / "model.yaml"
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return path


def _base_config() -> dict:
    data = yaml.safe_load(INDEX_FINGER.read_text())
    data["urdf"] = str(INDEX_FINGER_URDF)
    return data


def _error(tmp_path: Path, data: dict | str) -> str:
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message
    return message


def test_reference_plugin_loads():
    config = load_config(INDEX_FINGER)
    assert config.joints == ("mcp_abd", "mcp_flex", "pip_flex", "dip_flex")
    assert config.jerk_psd["pip_flex"] == 3.0e3  # written 3.0e3, read as a number


def test_exponent_without_dot_is_a_number(tmp_path):
    data = _base_config()
    data["noise"]["jerk_psd"] = "3e4"
    assert load_config(_write(tmp_path, data)).jerk_psd["mcp_abd"] == 3e4


def _mutate(key_path, value):
    def apply(data):
        target = data
        for key in key_path[:-1]:
            target = target[key]
        if value is _DELETE:
            del target[key_path[-1]]
        else:
            target[key_path[-1]] = value
        return data

    return apply


_DELETE = object()
CASES = {
    "unknown key suggests the closest": (_mutate(["segmnts"], []), ["segmnts", "did you mean 'segments'"]),
    "unknown nested key": (_mutate(["base", "prior", "stdxyz"], 0.1), ["base.prior.stdxyz", "std_xyz"]),
    "marker on unknown link lists links": (
        _mutate(["markers", "m1", "link"], "palm"),
        ["markers.m1.link", "'palm'", "metacarpal", "proximal"],
    ),
    "unknown tracked joint lists joints": (
        _mutate(["joints"], ["mcp_abd", "wrist"]),
        ["joints[1]", "'wrist'", "mcp_flex", "dip_flex"],
    ),
    "segment on unknown joint": (_mutate(["segments", 0, "joint"], "pip"), ["segments[0].joint", "'pip'", "pip_flex"]),
    "zero axis": (_mutate(["segments", 0, "axis"], [0, 0, 0]), ["segments[0].axis", "non-zero"]),
    "axis of wrong length": (_mutate(["segments", 0, "axis"], [1, 0]), ["segments[0].axis", "exactly 3"]),
    "axis not numbers": (_mutate(["segments", 0, "axis"], "x"), ["segments[0].axis", "list"]),
    "min above max": (_mutate(["segments", 0, "min"], 0.09), ["segments[0].min", "swap"]),
    "init outside bounds": (_mutate(["segments", 0, "init"], 0.1), ["segments[0].init", "outside"]),
    "negative std": (_mutate(["markers", "m2", "std"], -0.01), ["markers.m2.std", "negative"]),
    "wrong-length offset": (_mutate(["markers", "m2", "offset"], [0.01, 0.02]), ["markers.m2.offset", "exactly 3"]),
    "wrong-length prior": (_mutate(["base", "prior", "xyz"], [0, 0]), ["base.prior.xyz", "exactly 3"]),
    "no markers": (_mutate(["markers"], {}), ["markers", "no markers"]),
    "base link not the root": (_mutate(["base", "link"], "proximal"), ["base.link", "root", "metacarpal"]),
    "unknown base mode": (_mutate(["base", "mode"], "free"), ["base.mode", "floating"]),
    "missing urdf file": (_mutate(["urdf"], "nowhere.urdf"), ["urdf", "nowhere.urdf", "no such URDF"]),
    "negative marker noise": (_mutate(["noise", "marker_std"], -1), ["noise.marker_std", "negative"]),
    "noise for unknown marker": (_mutate(["noise", "marker_std"], {"m9": 0.002}), ["noise.marker_std.m9", "m1"]),
}


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_bad_config_gives_one_line_naming_key_and_fix(tmp_path, case):
    mutate, fragments = CASES[case]
    message = _error(tmp_path, mutate(_base_config()))
    for fragment in fragments:
        assert fragment in message, message


def test_unparsable_urdf(tmp_path):
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'>")
    data = _base_config()
    data["urdf"] = str(broken)
    message = _error(tmp_path, data)
    assert "not valid XML" in message and "broken.urdf" in message


def test_cli_reports_config_errors_in_one_line_with_exit_2(tmp_path, capsys):
    data = _base_config()
    data["markerz"] = {}
    path = _write(tmp_path, data)
    assert main(["check", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "did you mean 'markers'" in err


@pytest.fixture(scope="module")
def finger() -> MarkerModel:
    return MarkerModel.from_yaml(INDEX_FINGER)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda c: c["covariance"][0].__setitem__(1, c["covariance"][0][1] + 1e-3), "not symmetric"),
        (lambda c: c["covariance"].__setitem__(0, [-1.0] + c["covariance"][0][1:]), "not positive semi-definite"),
        (lambda c: c["covariance"].pop(), "list of rows"),
        (lambda c: c["parameter_names"].__setitem__(0, "pip_flex.lenght"), "not a parameter of this model"),
        (lambda c: c.pop("parameter_names"), "calibration.parameter_names"),
    ],
    ids=["asymmetric", "indefinite", "wrong shape", "unknown name", "no names"],
)
def test_a_bad_covariance_is_refused_in_one_line(scenario, finger, tmp_path, edit, message):
    _, result, _, _ = scenario
    path = tmp_path / "calib.yaml"
    write_calibrated_yaml(path, result, finger.config)
    data = yaml.safe_load(path.read_text())
    edit(data["calibration"])
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as err:
        MarkerModel.from_yaml(path)
    text = str(err.value)
    assert message in text and str(path) in text and "\n" not in text
