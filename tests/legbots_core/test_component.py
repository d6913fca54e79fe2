"""Component parameters: validation, quantization, and errors that name the culprit."""

from __future__ import annotations

from collections.abc import Mapping

import pytest

from legbots_core.component import Build, Component, Param, Part, lookup
from legbots_core.errors import ComponentError
from legbots_core.geometry import csg
from legbots_core.solid import CompileSettings, compile_component


def _plate(p: Mapping[str, float]) -> Build:
    plate = csg.Box((p["Length"], 10.0, p["Thickness"]))
    # Cutting a pocket deeper than the plate leaves nothing: an empty result.
    if p["Pocket"]:
        plate = plate - csg.Box((p["Length"] + 2, 12.0, p["Pocket"]))
    return Build("plate", dict(p), parts=(Part("plate", plate),))


PLATE = Component("plate", (
    Param("Length", 40, 10, 100, "mm"),
    Param("Thickness", 2.2, 1, 5, "mm", quantum=0.1),
    Param("Angle", 0, -90, 90, "deg"),
    Param("Pocket", 0, 0, 20, "mm"),
    Param("Legs", 4, 3, 8, "count"),
    Param("Ratio", 0.5, 0, 1, "ratio"),
), _plate, "a test plate")


def test_lengths_round_to_whole_mm_half_away_from_zero() -> None:
    r = PLATE.resolve({"Length": 60.4, "Angle": -12.5, "Thickness": 2.26, "Ratio": 0.123})
    assert r["Length"] == 60 and r["Angle"] == -13 and r["Thickness"] == pytest.approx(2.3)
    assert r["Ratio"] == 0.123
    assert PLATE.resolve({"Length": 60.6})["Length"] == 61


def test_range_is_checked_after_rounding() -> None:
    assert PLATE.resolve({"Length": 100.4})["Length"] == 100
    with pytest.raises(ComponentError) as e:
        PLATE.resolve({"Length": 100.6})
    assert e.value.component == "plate" and e.value.parameter == "Length"
    assert "outside its range [10, 100]" in str(e.value)


def test_an_unknown_parameter_names_the_component_and_lists_valid_ones() -> None:
    with pytest.raises(ComponentError, match=r"component 'plate', parameter 'Lenght'.*Length"):
        PLATE.resolve({"Lenght": 5})


@pytest.mark.parametrize("value", [float("nan"), float("inf"), "abc"])
def test_non_numbers_are_rejected(value: object) -> None:
    with pytest.raises(ComponentError, match="parameter 'Length'"):
        PLATE.resolve({"Length": value})  # type: ignore[dict-item]


def test_an_empty_result_names_the_component_and_the_moved_parameter() -> None:
    with pytest.raises(ComponentError) as e:
        compile_component(PLATE, {"Pocket": 5})
    msg = str(e.value)
    assert "component 'plate'" in msg and "empty" in msg and "Pocket=5" in msg


def test_a_default_outside_its_range_is_a_programming_error() -> None:
    with pytest.raises(ValueError, match="outside"):
        Param("X", 5, 10, 20)


def test_a_plate_thinner_than_the_voxel_pitch_still_weighs_right() -> None:
    """No voxel centre lies inside a 1 mm plate at 5 mm pitch, but the column rays cross it."""
    cb = compile_component(PLATE, {"Thickness": 1.0}, CompileSettings(voxel_pitch_mm=5.0))
    (part,) = cb.parts
    assert part.mass.mass_kg == pytest.approx(1250.0 * 40e-3 * 10e-3 * 1e-3, rel=1e-9)
    assert part.mass.volume_m3 == pytest.approx(40e-3 * 10e-3 * 1e-3, rel=0.02)


def test_lookup_suggests_close_names() -> None:
    with pytest.raises(ComponentError, match="did you mean plate"):
        lookup({"plate": PLATE}, "plat")


def test_source_digest_is_stable_hex() -> None:
    d = PLATE.source_digest()
    assert d == PLATE.source_digest() and len(d) == 64 and int(d, 16) >= 0


def test_build_records_the_quantized_values() -> None:
    b = PLATE.build({"Length": 59.7})
    assert b.params["Length"] == 60 and b.parts[0].shape == csg.Box((60.0, 10.0, 2.2))


def test_components_robots_and_searches_share_one_parameter_type_and_resolution() -> None:
    """One declaration, one rounding, one range check and one reason, wherever the
    parameter lives (a component, a robot file, a search space)."""
    import tomllib

    from legbots_core.errors import LegbotsError
    from legbots_core.experiment.binding import robot_specs
    from legbots_core.params import Param as CoreParam
    from legbots_core.params import quantize
    from legbots_core.robot import parse_robot
    from tests.legbots_core.robot.toy import TOY_ROBOT

    spec = parse_robot(tomllib.loads(TOY_ROBOT), "toy.toml")
    assert Param is CoreParam and all(type(p) is Param for p in spec.params)
    assert robot_specs(spec)["L1"] is spec.param("L1")  # the search's own type too
    p = spec.param("L1")
    comp = Component("one", (p,), _plate)
    for v in (p.min + 0.4, (p.min + p.max) / 2 + 0.5, p.max - 0.4, p.max + 0.4):
        assert comp.resolve({"L1": v})["L1"] == spec.resolve({"L1": v})["L1"] == quantize(v, 1)
    for bad in (p.max + 0.6, float("nan"), "abc"):
        with pytest.raises(ComponentError) as c:
            comp.resolve({"L1": bad})  # type: ignore[dict-item]
        with pytest.raises(LegbotsError) as r:
            spec.resolve({"L1": bad})  # type: ignore[dict-item]
        assert c.value.reason == r.value.reason  # type: ignore[attr-defined]
