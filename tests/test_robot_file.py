"""The robot file: PhantomX facts as data, validated on load with errors naming the field."""

import copy
import tomllib

import pytest

from robot.description import ROBOT_DIR, load_robot, parse_robot


def doc():
    with (ROBOT_DIR / "phantomx.toml").open("rb") as f:
        return tomllib.load(f)


def test_phantomx_facts(robot):
    assert [leg.name for leg in robot.legs] == ["left_front", "right_rear", "left_middle",
                                                 "right_front", "left_rear", "right_middle"]
    ids = {leg.name: leg.ids for leg in robot.legs}
    assert ids["right_front"] == (2, 4, 6) and ids["left_middle"] == (13, 15, 17)
    assert (robot.coxa_m, robot.femur_m, robot.tibia_m) == (0.052, 0.066, 0.133)
    assert sorted(robot.servo_ids.tolist()) == list(range(1, 19))
    assert 1.9 < robot.total_mass_kg < 2.2  # ~2 kg, 18 servos 0.98 kg of it
    assert len(robot.joint_names) == 18 and robot.joint_names[1] == "left_front_femur"
    assert (robot.sit_femur_rad, robot.sit_tibia_rad) == (0.6, -0.3)  # the sit-down pose ([sit])


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["geometry"].pop("femur_m"), "geometry.femur_m"),
    (lambda d: d["geometry"].update(tibia_m=-1), "geometry.tibia_m"),
    (lambda d: d["leg"][2].update(ids=[1, 2]), r"leg\[2\].ids"),
    (lambda d: d["leg"][3].update(ids=[1, 40, 41]), r"leg\[3\].ids repeats servo id \[1\]"),
    (lambda d: d["leg"][0].update(directions=[1, 0, 1]), r"leg\[0\].directions"),
    (lambda d: d["limits"].update(femur_rad=[1, -1]), "limits.femur_rad"),
    (lambda d: d["leg"].pop(), "expected 6"),
    (lambda d: d["sit"].update(femur_rad=2.0), r"sit.femur_rad must be a number within the joint's limits"),
    (lambda d: d.pop("sit"), "sit"),
], ids=["missing", "negative", "ids-count", "ids-repeat", "direction", "limits-order", "five-legs", "sit-range",
        "sit-missing"])
def test_bad_robot_file_names_the_field(mutate, message):
    d = copy.deepcopy(doc())
    mutate(d)
    with pytest.raises(ValueError, match=message):
        parse_robot(d)


def test_unknown_robot():
    with pytest.raises(ValueError, match="unknown robot 'nonesuch'.*phantomx"):
        load_robot("nonesuch")
