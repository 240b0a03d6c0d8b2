import pytest

from rulealign.spec import RequirementSpec, SpecError


def test_defaults_and_thresholds():
    s = RequirementSpec(T_set=25.04)
    assert (s.T_low, s.T_high, s.T_safe_low, s.T_safe_high) == (23.0, 27.0, 20.0, 30.0)


@pytest.mark.parametrize(
    "kwargs, field_name",
    [
        ({"band": 0.0}, "band"),
        ({"band": -1.0}, "band"),
        ({"band": 0.01}, "band"),
        ({"band": 3.0, "safety_margin": 3.0}, "safety_margin"),
        ({"Q": 0.0}, "Q"),
        ({"unit": "2"}, "unit"),
        ({"unit": "+"}, "unit"),
        ({"unit": "Q Q"}, "unit"),
        ({"unit": ""}, "unit"),
        ({"T_set": float("nan")}, "T_set"),
        ({"T_set": "25"}, "T_set"),
    ],
)
def test_bad_values_name_the_field(kwargs, field_name):
    with pytest.raises(SpecError) as e:
        RequirementSpec(**kwargs)
    assert e.value.field_name == field_name
    assert field_name in str(e.value) and "allowed" in str(e.value)


def test_unit_words_are_allowed():
    assert RequirementSpec(unit="kW").unit == "kW"
    assert RequirementSpec(unit="F").unit == "F"


def test_from_yaml(tmp_path):
    p = tmp_path / "spec.yaml"
    p.write_text("spec:\n  T_set: 21.5\n  band: 1.5\n  safety_margin: 4.0\n  unit: F\n")
    s = RequirementSpec.from_yaml(p)
    assert (s.T_set, s.band, s.unit, s.T_high) == (21.5, 1.5, "F", 23.0)
    p.write_text("T_set: 21.5\nbandwidth: 3\n")
    with pytest.raises(SpecError, match="bandwidth"):
        RequirementSpec.from_yaml(p)
