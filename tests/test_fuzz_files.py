"""Hypothesis fuzzing of the demonstration-set and learned-weights parsers: a bad file is a ValueError
of one line naming the file, never another exception (TypeError, RecursionError, ...)."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import Weights
from tuning.demos import DemoSet
from tuning.weights_file import load_weights, read_weights_file, write_weights

json_value = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=5),
                          lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner,
                                                                                      max_size=4),
                          max_leaves=12)


@pytest.fixture(scope="module")
def demo_doc(tmp_path_factory):
    from planner import TurnPlanner, TurnRequest, load_envelope
    from tuning.demos import generate_self_set

    planner = TurnPlanner(load_envelope("ah1s"), 40)
    ds = generate_self_set([Weights.from_log10_ratio(0.0)], TurnRequest(60, 90), planner, name="fuzz")
    return json.loads(json.dumps(ds.to_dict()))


def _set_path(doc, path, value):
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:3]):
            yield from _paths(v, prefix + (i,))


def _one_line_value_error(fn, path):
    try:
        fn(path)
    except ValueError as exc:
        assert str(path) in str(exc) and "\n" not in str(exc), str(exc)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_demo_set_with_any_field_replaced(demo_doc, tmp_path, data):
    paths = [p for p in _paths(demo_doc) if p]
    doc = json.loads(json.dumps(demo_doc))
    target = data.draw(st.sampled_from(paths))
    _set_path(doc, target, data.draw(json_value))
    path = tmp_path / "demos.json"
    path.write_text(json.dumps(doc))
    _one_line_value_error(DemoSet.load, path)


@pytest.mark.parametrize("text", ["[" * 200_000, '{"a":' * 100_000, "\xff\xfe garbage", "", "null", "3",
                                  '{"format": "heliturn-demos", "version": 1, "meta": 5}'])
def test_demo_set_pathological_files(tmp_path, text):
    path = tmp_path / "demos.json"
    path.write_bytes(text.encode("utf-8", "surrogateescape") if isinstance(text, str) else text)
    with pytest.raises(ValueError, match="demos.json"):
        DemoSet.load(path)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.sampled_from(["wt", "ws", "log10_ratio", "smoothness"]), value=json_value)
def test_weights_file_with_a_bad_value(tmp_path, key, value):
    path = tmp_path / "w.toml"
    write_weights(path, Weights(10.0, 990.0))
    doc = read_weights_file(path)
    import tomli_w

    doc["weights"][key] = value
    try:
        path.write_text(tomli_w.dumps(doc))
    except (TypeError, ValueError):  # not representable in TOML (None, mixed arrays): nothing to read
        return
    _one_line_value_error(lambda p: load_weights(p, 90.0), path)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=512))
def test_weights_file_random_bytes(tmp_path, data):
    path = tmp_path / "w.toml"
    path.write_bytes(data)
    _one_line_value_error(lambda p: load_weights(p, 90.0), path)


def test_weights_piecewise_keys_that_are_not_numbers(tmp_path):
    path = tmp_path / "w.toml"
    path.write_text('[weights]\nwt = 1.0\nws = 2.0\n[piecewise.abc]\nwt = 1.0\nws = 2.0\n')
    with pytest.raises(ValueError, match="w.toml"):
        load_weights(path, 90.0)
    assert math.isfinite(load_weights(path).log10_ratio)
