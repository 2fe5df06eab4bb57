"""`artic-est check`: the table, the JSON, and the directions the priors decide."""

from __future__ import annotations

import json

from artic_est.cli import main

from conftest import CHAIN_FLOATING, INDEX_FINGER_URDF


def test_check_plugin_prints_joints_markers_parameters_and_prior_decided(capsys):
    assert main(["check", "--plugin", "index_finger"]) == 0
    out = capsys.readouterr().out
    assert "mcp_abd" in out and "revolute" in out and "-20.1" in out  # limits in degrees
    assert "m7" in out and "distal" in out and "15.0" in out  # offsets in mm
    assert "pip_flex.length" in out and "45.00" in out
    assert "mode fixed" in out
    decided = out.split("priors decide them")[1]
    assert "mcp_abd" in decided and "dip_flex" in decided  # the two exact null directions


def test_check_json_has_the_documented_keys(capsys):
    assert main(["check", "--urdf", str(INDEX_FINGER_URDF), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {"nq", "nv", "joints", "markers", "parameters"} <= set(info)
    assert info["nq"] == 4 and [m["name"] for m in info["markers"]] == [f"m{i}" for i in range(1, 8)]


def test_check_floating_base(capsys):
    assert main(["check", "--config", str(CHAIN_FLOATING), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["base"]["mode"] == "floating" and info["nv"] == 9


def test_check_unknown_plugin_lists_valid_ones(capsys):
    assert main(["check", "--plugin", "pinky"]) == 2
    err = capsys.readouterr().err
    assert "index_finger" in err and err.count("\n") == 1
