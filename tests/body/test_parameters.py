"""The parameter table (body/parameters.py): layout, names, units, bounds, priors, and a calibration's covariance."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from artic_est.body.model import MarkerModel
from artic_est.body.parameters import build_parameters, parameter_covariance
from artic_est.config import load_config
from artic_est.errors import ConfigError

from conftest import CHAIN, CHAIN_FLOATING, INDEX_FINGER, assert_close


def test_parameters_have_names_slices_bounds_and_priors():
    model = MarkerModel.from_yaml(INDEX_FINGER)
    prm = model.params
    assert prm.names[prm.base] == ("base.x", "base.y", "base.z", "base.rx", "base.ry", "base.rz")
    assert prm.names[prm.segments] == ("pip_flex.length", "dip_flex.length")
    assert len(prm.names[prm.offsets]) == 3 * 7
    assert_close(prm.values[prm.segments], [0.045, 0.025])
    assert_close(prm.lower[prm.segments], [0.02, 0.01])
    assert_close(prm.std[prm.index("m3.y")], 0.01)


@pytest.mark.parametrize("path", [CHAIN, CHAIN_FLOATING], ids=["chain", "chain_floating"])
def test_the_table_follows_the_config(path):
    config = load_config(path)
    prm = build_parameters(config)
    n_base = 0 if config.base.mode == "floating" else 6
    assert len(prm) == n_base + len(config.segments) + 3 * len(config.markers) == len(prm.values) == len(prm.units)
    assert (prm.base, prm.segments) == (slice(0, n_base), slice(n_base, n_base + len(config.segments)))
    assert prm.units == ("m",) * 3 * (n_base > 0) + ("rad",) * 3 * (n_base > 0) + ("m",) * (len(prm) - n_base)
    if n_base:
        assert_close(prm.values[:3], config.base.prior.xyz)
        assert_close(prm.values[3:6], np.zeros(3))  # a rotation vector from the prior rotation
        assert_close(prm.std[prm.base], [*config.base.prior.std_xyz, *config.base.prior.std_rot])
    for k, segment in enumerate(config.segments):
        n = prm.segments.start + k
        assert prm.names[n] == f"{segment.joint}.length"
        assert (prm.values[n], prm.lower[n], prm.upper[n], prm.std[n]) == (segment.init, segment.min, segment.max, segment.std)
    offsets = prm.values[prm.offsets].reshape(-1, 3)
    assert_close(offsets, [m.offset for m in config.markers])
    assert np.all(np.isinf(prm.lower[prm.offsets])) and np.all(np.isinf(prm.upper[prm.offsets]))
    assert prm.index(f"{config.markers[-1].name}.z") == len(prm) - 1


def test_a_calibration_covariance_lands_on_its_names_and_the_rest_keeps_its_prior():
    config = load_config(CHAIN)
    prm = build_parameters(config)
    assert parameter_covariance(config, prm) is None
    names = (prm.names[7], prm.names[2])
    matrix = np.array([[4e-6, 1e-6], [1e-6, 9e-6]])
    out = parameter_covariance(dataclasses.replace(config, covariance=(names, matrix)), prm)
    assert out is not None
    assert_close(out[np.ix_([7, 2], [7, 2])], matrix, atol=0)
    others = np.setdiff1d(np.arange(len(prm)), [2, 7])
    assert_close(np.diag(out)[others], prm.std[others] ** 2, atol=0)
    assert np.count_nonzero(out - np.diag(np.diag(out))) == 2  # one covariance, written twice


def test_a_covariance_naming_an_unknown_parameter_is_refused():
    config = load_config(CHAIN)
    bad = dataclasses.replace(config, covariance=(("m9.x",), np.eye(1)))
    with pytest.raises(ConfigError, match=r"calibration\.parameter_names: 'm9\.x' is not a parameter of this model") as error:
        parameter_covariance(bad, build_parameters(config))
    assert "\n" not in str(error.value) and "delete calibration.covariance" in str(error.value)
