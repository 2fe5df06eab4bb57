"""The config's schema (config/schema.py): the keys each mapping takes are its value type's fields; the types are frozen."""

from __future__ import annotations

import dataclasses

import pytest

from artic_est.config import schema
from artic_est.config.schema import (
    BASE_KEYS,
    COUPLING_KEYS,
    MARKER_KEYS,
    PRIOR_KEYS,
    SEGMENT_KEYS,
    BaseConfig,
    BasePrior,
    CouplingConfig,
    MarkerConfig,
    SegmentConfig,
    vec3,
)

from conftest import INDEX_FINGER


@pytest.mark.parametrize(
    ("keys", "value_type", "not_keys"),
    [
        (BASE_KEYS, BaseConfig, ()),
        (PRIOR_KEYS, BasePrior, ()),
        (SEGMENT_KEYS, SegmentConfig, ()),
        (MARKER_KEYS, MarkerConfig, ("name",)),  # a marker's name is its key in `markers:`
        (COUPLING_KEYS, CouplingConfig, ()),
    ],
    ids=["base", "prior", "segment", "marker", "coupling"],
)
def test_each_mappings_keys_are_its_value_types_fields(keys, value_type, not_keys):
    assert keys == tuple(f.name for f in dataclasses.fields(value_type) if f.name not in not_keys)


def test_the_value_types_are_frozen():
    from artic_est.config import load_config

    config = load_config(INDEX_FINGER)
    for value in (config, config.base, config.base.prior, config.markers[0]):
        with pytest.raises(dataclasses.FrozenInstanceError):
            value.name = "x"


def test_vec3_takes_exactly_three_numbers():
    assert vec3([1, "2", 3.5]) == (1.0, 2.0, 3.5)
    for wrong in ([1, 2], [1, 2, 3, 4]):
        with pytest.raises(ValueError):
            vec3(wrong)


def test_all_names_every_constant_type_and_function_the_module_defines():
    defined = {
        name
        for name, value in vars(schema).items()
        if not name.startswith("_") and (name.isupper() or getattr(value, "__module__", None) == schema.__name__)
    }
    assert set(schema.__all__) == defined | {"Vec3"}  # a type alias belongs to no module
