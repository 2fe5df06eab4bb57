"""A model as plain data (body/description.py): JSON-ready, one entry per joint, marker and parameter, None for no bound."""

from __future__ import annotations

import json

import numpy as np

from artic_est.body.description import describe
from artic_est.body.model import MarkerModel


def test_describe_is_json_and_lists_what_the_model_holds(model_path):
    model = MarkerModel.from_yaml(model_path)
    info = json.loads(json.dumps(describe(model), allow_nan=False))  # plain data: no numpy, no inf
    assert (info["name"], info["nq"], info["nv"]) == (model.config.name, model.nq, model.nv)
    assert info["base"] == {"link": model.config.base.link, "mode": model.config.base.mode}
    assert [j["name"] for j in info["joints"]] == list(model.joint_names)
    assert [m["name"] for m in info["markers"]] == list(model.marker_names)
    assert [m["noise_std_m"] for m in info["markers"]] == [float(s) for s in model.marker_std]
    assert [p["name"] for p in info["parameters"]] == list(model.params.names)
    assert [p["value"] for p in info["parameters"]] == model.params.values.tolist()


def test_unbounded_values_are_none_and_bounded_ones_are_the_tables(model_path):
    model = MarkerModel.from_yaml(model_path)
    info = describe(model)
    table = model.joint_table
    for n, joint in enumerate(info["joints"]):
        assert (joint["type"], joint["idx_q"], joint["idx_v"], joint["unit"]) == (
            table.kinds[n], int(table.q_index[n]), int(table.v_index[n]), table.units[n]
        )  # fmt: skip
        if table.continuous[n]:
            assert joint["lower"] is None and joint["upper"] is None
        else:
            assert (joint["lower"], joint["upper"]) == (table.lower[n], table.upper[n])
    for p, lower, upper in zip(info["parameters"], model.params.lower, model.params.upper):
        assert p["lower"] == (None if np.isinf(lower) else lower) and p["upper"] == (None if np.isinf(upper) else upper)
