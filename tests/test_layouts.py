"""Layouts: the paper's by name, files, the validator's messages, the random generator."""

import json

import numpy as np
import pytest

from multihyrl import layouts
from multihyrl.errors import LayoutError


def test_paper_layouts_pass_cleanly():
    for name in ["canonical", "paper-4", "paper-8", "paper-10", "ctf"]:
        assert layouts.validate(layouts.load(name)) == [], name


def test_appendix_c_layouts_declare_what_they_relax():
    assert {v.prop for v in layouts.validate(layouts.load("radii-varied"))} == {"O1"}
    assert {v.prop for v in layouts.validate(layouts.load("moving"))} == {"O1", "O3"}
    assert layouts.load("paper-4").centres.tolist() == [[-2, -2], [-2, 2], [2, 2], [2, -2]]


def test_moving_layout_moves():
    m = layouts.load("moving")
    c0, c3 = np.asarray(m.centres_at(0.0)), np.asarray(m.centres_at(3.0))  # a quarter period
    np.testing.assert_allclose(c3[0], [-1.5, 1.0], atol=1e-5)
    np.testing.assert_allclose(c0[1], [1.5, 1.0], atol=1e-5)


def test_constructor_errors():
    with pytest.raises(LayoutError, match="radius must be > 0"):
        layouts.Layout(centres=[(3, 3)], radii=0.0)
    with pytest.raises(LayoutError, match="NaN"):
        layouts.Layout(centres=[(3, float("nan"))])
    with pytest.raises(LayoutError, match="obstacles 1 and 2 overlap"):
        layouts.Layout(centres=[(3, 3), (3.5, 3)])
    with pytest.raises(LayoutError, match="shape"):
        layouts.Layout(centres=[1, 2, 3])
    with pytest.raises(LayoutError, match=r"set point \(.*\) lies inside"):
        layouts.Layout(centres=[(0.2, 0)])
    with pytest.raises(LayoutError, match="2 radii for 3"):
        layouts.Layout(centres=[(3, 3), (-3, 3), (3, -3)], radii=[0.5, 0.5])


def test_validator_names_properties_and_obstacles():
    layout = layouts.Layout(centres=[(3, 0), (5, 0), (0, 1.5)], radii=[0.5, 0.5, 0.4])
    found = layouts.validate(layout)
    props = {(v.prop, v.obstacles) for v in found}
    assert ("O2", (1, 2)) in props and ("O3", (3,)) in props and any(p == "O1" for p, _ in props)
    with pytest.raises(LayoutError) as err:
        layouts.check(layout)
    assert "(O2) obstacles 1 and 2" in str(err.value) and "(O3) obstacle 3" in str(err.value)
    relaxed = layout.replace(relaxes=("O1", "O2", "O3"))
    assert len(layouts.check(relaxed)) == len(found)


def test_files(tmp_path):
    good = tmp_path / "mine.json"
    good.write_text(json.dumps({"centres": [[3, 3], [-3, -3]], "radii": 0.5, "setpoint": [0, 0]}))
    assert layouts.load(str(good)).n_obstacles == 2
    toml = tmp_path / "mine.toml"
    toml.write_text('centres = [[3.0, 3.0], [-3.0, 3.0]]\nradii = [0.5, 0.5]\nsetpoint = [0.0, 0.0]\n')
    assert layouts.load(str(toml)).name == "mine"
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(LayoutError, match="not valid JSON"):
        layouts.load(str(bad))
    (tmp_path / "keys.json").write_text(json.dumps({"centers": [[3, 3]]}))
    with pytest.raises(LayoutError, match="unknown key"):
        layouts.load(str(tmp_path / "keys.json"))
    with pytest.raises(LayoutError, match="unknown layout"):
        layouts.load("paper-99")
    with pytest.raises(LayoutError, match="cannot read"):
        layouts.load(str(tmp_path / "missing.json"))


def test_roundtrip_dict():
    for name in layouts.names():
        layout = layouts.load(name)
        again = layouts.from_dict(layout.to_dict())
        np.testing.assert_allclose(again.centres, layout.centres)
        np.testing.assert_allclose(np.asarray(again.centres_at(2.0)), np.asarray(layout.centres_at(2.0)), atol=1e-5)


def test_random_layout_is_seeded_and_valid():
    a = layouts.random_layout(7, 8)
    b = layouts.random_layout(7, 8)
    np.testing.assert_array_equal(a.centres, b.centres)
    assert layouts.validate(a) == []
    assert not np.array_equal(a.centres, layouts.random_layout(8, 8).centres)
    with pytest.raises(LayoutError, match="could not place"):
        layouts.random_layout(0, 200, max_tries=2000)


def test_visible_bound():
    assert layouts.load("paper-4").max_visible == 1
    assert layouts.load("paper-8").max_visible == 2
    assert layouts.load("canonical").max_visible == 1
