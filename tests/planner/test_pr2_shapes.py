"""The PR2's two arms are one model of the same links, taken from the URDF's meshes."""

from __future__ import annotations

import numpy as np
import pytest

from planner.meshes import (
    PR2_ARM_SHAPES,
    MeshError,
    collision_vertices,
    description_dir,
    enclosing_radius,
    outside,
    pr2_shapes,
)
from planner.robot import load_robot

# C.json's shape names for each mesh-derived shape: (moving right arm, tucked left arm)
NAMES = {
    "upper_arm": ("upper_arm", "l_upper_arm"),
    "forearm": ("forearm", "l_forearm"),
    "gripper": ("wrist_to_tool", "l_gripper"),
    "shoulder_lift": (None, "l_shoulder_lift_link"),
}


@pytest.fixture(scope="module")
def urdf():
    return description_dir("pr2_description") / "urdf" / "pr2.urdf"


def test_both_arms_take_their_radii_from_the_same_meshes(urdf):
    robot = load_robot("C")
    col = robot.data["collision"]
    moving = {link["name"]: link["radius"] for link in col["arm_links"]}
    tucked = {s["name"]: s["radius"] for s in col["tucked_left_arm"]["shapes"]}
    right, left = pr2_shapes(urdf, "r"), pr2_shapes(urdf, "l")
    assert right == left  # the URDF's two arms share their meshes
    for shape, (r_name, l_name) in NAMES.items():
        if r_name is not None:
            assert moving[r_name] == right[shape], r_name
        assert tucked[l_name] == left[shape], l_name
    # the thin model this replaces had 5 / 4 / 4 cm against the tucked arm's 8.6 / 6.6 / 5
    assert moving["upper_arm"] > 0.086 and moving["forearm"] > 0.066


@pytest.mark.parametrize("side", ["r", "l"])
def test_every_mesh_vertex_lies_inside_its_shape(urdf, side):
    for _shape, link, end in PR2_ARM_SHAPES:
        mesh = collision_vertices(urdf, f"{side}_{link}")
        radius = enclosing_radius(mesh.vertices, np.zeros(3), np.array(end))
        assert len(mesh.vertices) > 50
        assert not len(outside(mesh.vertices, [(np.zeros(3), np.array(end), radius)]))
        # and the radius is tight: one millimetre less leaves a vertex out
        tighter = [(np.zeros(3), np.array(end), radius - 0.001)]
        assert len(outside(mesh.vertices, tighter))


def test_the_tool_plane_clears_the_table_with_the_links_that_end_on_it():
    """With the approach horizontal the wrist and the tool frame are on the tool plane:
    the links that end there must clear the table top by their radius and the
    clearance, as the body's table check demands of every link end."""
    robot = load_robot("C")
    col = robot.data["collision"]
    top, clearance = float(col["table"]["top_z"]), float(col["clearance"])
    on_plane = [
        link["radius"]
        for link in col["arm_links"]
        if link["to"] in ("r_wrist_flex_joint", "r_gripper_tool_joint")
    ]
    assert robot.tool_plane_z >= top + max(on_plane) + clearance - 1e-12
    assert robot.tool_plane_z - (top + max(on_plane) + clearance) < 0.01  # and no higher


def test_a_missing_link_or_mesh_is_named(urdf, tmp_path):
    with pytest.raises(MeshError, match="no link named 'r_nothing'"):
        collision_vertices(urdf, "r_nothing")
    broken = tmp_path / "arm.urdf"
    broken.write_text(
        '<robot name="x"><link name="a"><collision><geometry>'
        '<mesh filename="meshes/gone.stl"/></geometry></collision></link></robot>'
    )
    with pytest.raises(MeshError, match="mesh file .*gone.stl is missing"):
        collision_vertices(broken, "a")
    with pytest.raises(MeshError, match="no_such_description"):
        description_dir("no_such_description")


@pytest.mark.parametrize("name", ["A", "B", "C"])
def test_the_neutral_configuration_satisfies_the_robots_constraints(name):
    """Every demonstration starts there: a neutral configuration off the tool plane or in
    the body's way makes every solve from it infeasible."""
    from planner.constraints import constraint_violation

    robot = load_robot(name)
    assert np.all(constraint_violation(robot, robot.neutral_q) < 1e-8)
