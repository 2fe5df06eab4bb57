"""Reading a config file (config/load.py): the YAML itself (syntax, duplicate keys, not a mapping), a bare URDF's config."""

from __future__ import annotations

import re

import pytest

from artic_est.config import config_from_urdf, load_config, load_yaml
from artic_est.config.urdf import read_urdf
from artic_est.errors import ConfigError

from conftest import INDEX_FINGER, INDEX_FINGER_URDF, MODELS


def test_yaml_syntax_error_names_its_line(tmp_path):
    path = tmp_path / "model.yaml"
    path.write_text("name: x\nurdf: a.urdf\nbase: {link: [\n")
    with pytest.raises(ConfigError, match="^" + re.escape(f"{path}: YAML syntax error at line")) as error:
        load_config(path)
    assert "\n" not in str(error.value)


def test_duplicate_marker_names_are_refused(tmp_path):
    path = tmp_path / "model.yaml"
    text = INDEX_FINGER.read_text().replace("../../urdf/index_finger.urdf", str(INDEX_FINGER_URDF))
    path.write_text(text.replace("  m2: {link: metacarpal", "  m1: {link: metacarpal"))
    with pytest.raises(ConfigError) as error:
        load_config(path)
    message = str(error.value)
    assert message.startswith(str(path)) and "\n" not in message
    assert "duplicate key 'm1'" in message and "line" in message


def test_a_missing_file_and_a_file_that_is_no_mapping_are_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"absent\.yaml: no such config file; check the path$"):
        load_yaml(tmp_path / "absent.yaml")
    for text in ("", "- a\n- b\n"):
        (tmp_path / "x.yaml").write_text(text)
        with pytest.raises(ConfigError, match=r"x\.yaml: expected a YAML mapping with keys \['name', 'urdf'"):
            load_yaml(tmp_path / "x.yaml")


def test_load_yaml_keeps_nesting_and_a_key_repeated_in_two_mappings(tmp_path):
    (tmp_path / "x.yaml").write_text("a: {std: 1}\nb: {std: 2}\n")
    assert load_yaml(tmp_path / "x.yaml") == {"a": {"std": 1}, "b": {"std": 2}}


def test_load_config_resolves_the_urdf_beside_the_file_and_records_its_source():
    config = load_config(MODELS / "chain.yaml")
    assert config.urdf == (MODELS / "chain.urdf").resolve()
    assert config.source == (MODELS / "chain.yaml").resolve()
    assert config.name == "chain"  # no `name:`: the file's stem


def test_config_from_urdf_tracks_every_movable_joint_and_takes_every_marker_link():
    config = config_from_urdf(INDEX_FINGER_URDF)
    info = read_urdf(INDEX_FINGER_URDF)
    assert config.name == INDEX_FINGER_URDF.stem and config.source is None
    assert config.joints == info.movable_joints
    assert [(m.name, m.link, m.offset) for m in config.markers] == list(info.marker_links)
    assert config.base.link == info.root and config.segments == () and config.couplings == ()
