"""``python -m planner robot import``: a robot file from a URDF (planner.robot_import).

The chains are checked against Pinocchio's forward kinematics of the same URDF, the
PR2's against the shipped C.json, the shapes against every collision vertex, and each
bad input for its one-line error and for no file written.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planner.body import collision_model, configuration_gap
from planner.cli import main
from planner.meshes import description_dir, outside
from planner.robot import load_robot
from planner.robot_import import RobotImportError, import_robot, link_vertices, load_urdf
from tests.support.requirements import require_module

pin = require_module("pinocchio")

PR2_URDF = description_dir("pr2_description") / "urdf" / "pr2.urdf"
PANDA_URDF = description_dir("panda_description") / "urdf" / "panda.urdf"
C_FILE = Path(__file__).parents[2] / "planner" / "robots" / "C.json"

# C.json's choices: the chain from the footprint to the right gripper's tool frame, the
# torso held at 0.1 m; the left arm tucked (C's tucked_left_arm q, pr2_tuck_arms)
PR2_ARGS = dict(base="base_footprint", tip="r_gripper_tool_frame")
PR2_TORSO = {"torso_lift_joint": 0.1}
PR2_TUCK = {
    "l_shoulder_pan_joint": 0.06024,
    "l_shoulder_lift_joint": 1.248526,
    "l_upper_arm_roll_joint": 1.78907,
    "l_elbow_flex_joint": -1.683386,
    "l_forearm_roll_joint": -1.7343417,
    "l_wrist_flex_joint": -0.0962141,
    "l_wrist_roll_joint": -0.0864407,
}
PANDA_ARGS = dict(base="panda_link0", tip="panda_hand_tcp")
PANDA_FINGERS = {"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02}


def _write(tmp_path: Path, data: dict, name: str) -> Path:
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(data, indent=2))
    return path


@pytest.fixture(scope="module")
def pr2(tmp_path_factory):
    data = import_robot(PR2_URDF, fixed={**PR2_TORSO, **PR2_TUCK}, plane=0.78, **PR2_ARGS)
    return data, load_robot(_write(tmp_path_factory.mktemp("pr2"), data, "pr2"))


@pytest.fixture(scope="module")
def panda(tmp_path_factory):
    data = import_robot(PANDA_URDF, fixed=PANDA_FINGERS, plane=0.3, **PANDA_ARGS)
    return data, load_robot(_write(tmp_path_factory.mktemp("panda"), data, "panda"))


# -- the PR2's chain is C's ---------------------------------------------------------------
def test_pr2_chain_is_c_chain(pr2):
    data, _ = pr2
    c = json.loads(C_FILE.read_text())
    got, want = data["chain"], c["chain"]
    assert [e["name"] for e in got] == [e["name"] for e in want]
    assert [e["type"] for e in got] == [e["type"] for e in want]
    urdf = load_urdf(PR2_URDF)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g["origin"], w["origin"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(g.get("axis", [0, 0, 1]), w.get("axis", [0, 0, 1]), atol=1e-9)
        assert abs(g.get("fixed_value", 0.0) - w.get("fixed_value", 0.0)) < 1e-9
        assert "rpy" not in g
        if w["type"] == "prismatic":  # held: no limits in the file
            assert "limits" not in g
            continue
        if w["type"] == "fixed":
            continue
        # the importer writes the URDF's soft limits exactly
        joint = urdf.joint_map[g["name"]]
        sc = joint.safety_controller
        if w["type"] == "continuous":
            assert g["limits"] == [None, None] == w["limits"]
            continue
        assert g["limits"] == [sc.soft_lower_limit, sc.soft_upper_limit]
        if g["name"] == "r_shoulder_pan_joint":
            # C.json writes these soft limits to 0.1 mrad (-2.1354, 0.5646)
            np.testing.assert_allclose(g["limits"], w["limits"], rtol=0, atol=5e-5)
        elif g["name"] == "r_wrist_flex_joint":
            # C.json's lower limit is -2.0, beyond the soft -1.994 (within <limit> -2.094)
            assert w["limits"] == [-2.0, -0.1]
            assert g["limits"] == [-1.994, -0.1]
        else:
            np.testing.assert_allclose(g["limits"], w["limits"], rtol=0, atol=1e-9)
    assert data["display_points"] == c["display_points"]
    assert [link["length"] for link in data["links"]] == [link["length"] for link in c["links"]]
    assert data["tool_plane"] == {"z": 0.78}


def test_pr2_collision_model(pr2):
    data, robot = pr2
    model = collision_model(robot)
    assert model is not None and model.table_points == []
    body = {s["name"] for s in data["collision"]["body"]}
    # the fixed body: the base, torso, head and the tucked left arm; the right arm moves
    assert {"base_link", "torso_lift_link", "head_tilt_link", "l_forearm_link"} <= body
    assert not any(name.startswith("r_") for name in body)
    moving = {s["name"] for s in data["collision"]["arm_links"]}
    assert {"r_upper_arm_link", "r_forearm_link", "r_gripper_palm_link"} <= moving
    # pairs that overlap at the zero configuration are not checked, so it is clear
    assert configuration_gap(robot, robot.neutral_q)[0] > 0.0
    assert len(model.all_pairs) == len(model.samples) * len(model.shapes) - sum(
        sum(1 for s in model.samples if s.label.split("@")[0] == a)
        for a, _ in data["collision"]["ignore"]
    )


# -- forward kinematics against Pinocchio's --------------------------------------------------
def _pin_frames(urdf: Path, robot, base: str, values: dict[str, float]) -> dict[str, np.ndarray]:
    """Every chain element's child-link pose in the base frame (Pinocchio, 4 x 4)."""
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    q = pin.neutral(model)
    for jid in range(1, model.njoints):
        name = model.names[jid]
        if name not in values:
            continue
        j = model.joints[jid]
        if j.nq == 2:  # continuous: cos, sin
            q[j.idx_q : j.idx_q + 2] = [np.cos(values[name]), np.sin(values[name])]
        else:
            q[j.idx_q] = values[name]
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    urdf_model = load_urdf(urdf)

    def pose(link: str) -> np.ndarray:
        return data.oMf[model.getFrameId(link)].homogeneous

    base_inv = np.linalg.inv(pose(base))
    return {el.name: base_inv @ pose(urdf_model.joint_map[el.name].child) for el in robot.chain}


@pytest.mark.parametrize(
    ("which", "urdf", "base", "held"),
    [
        ("pr2", PR2_URDF, "base_footprint", {**PR2_TORSO, **PR2_TUCK}),
        ("panda", PANDA_URDF, "panda_link0", PANDA_FINGERS),
    ],
)
def test_forward_kinematics_is_pinocchios(which, urdf, base, held, request):
    _, robot = request.getfixturevalue(which)
    lo, hi = robot.limit_arrays()
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    rng = np.random.default_rng(7)
    qs = lo + rng.uniform(size=(20, robot.n_q)) * (hi - lo)
    pts_all = robot.points_np(qs)
    for q, pts in zip(qs, pts_all, strict=True):
        values = dict(held) | dict(zip(robot.joint_names, q, strict=True))
        frames = _pin_frames(urdf, robot, base, values)
        for k, el in enumerate(robot.chain):
            np.testing.assert_allclose(pts[k], frames[el.name][:3, 3], rtol=0, atol=1e-9)
        _, rot = robot.frames_np(q)
        tip = frames[robot.chain[-1].name]
        np.testing.assert_allclose(np.array(rot, float), tip[:3, :3], rtol=0, atol=1e-9)
        # the workspace plane of an imported robot is the base's x-y
        np.testing.assert_allclose(robot.ee_np(q), tip[:2, 3], rtol=0, atol=1e-9)


def test_panda_chain(panda):
    data, robot = panda
    assert robot.joint_names == [f"panda_joint{k}" for k in range(1, 8)]
    assert [e["name"] for e in data["chain"]][-3:] == [
        "panda_joint8",
        "panda_hand_joint",
        "panda_hand_tcp_joint",
    ]
    assert data["chain"][1]["rpy"] == pytest.approx([-np.pi / 2, 0.0, 0.0], abs=1e-12)
    assert robot.joint_limits[3] == (-3.0718, -0.0698)
    names = [s["name"] for s in data["collision"]["arm_links"]]
    assert "panda_leftfinger" in names and "panda_hand" in names
    assert [s["name"] for s in data["collision"]["body"]] == ["panda_link0"]


# -- shapes contain every collision vertex ------------------------------------------------------
@pytest.mark.parametrize(
    ("which", "urdf", "base", "held"),
    [
        ("pr2", PR2_URDF, "base_footprint", {**PR2_TORSO, **PR2_TUCK}),
        ("panda", PANDA_URDF, "panda_link0", PANDA_FINGERS),
    ],
)
def test_shapes_contain_every_vertex(which, urdf, base, held, request):
    data, robot = request.getfixturevalue(which)
    model = pin.buildModelFromUrdf(str(urdf))
    pdata = model.createData()
    urdf_model = load_urdf(urdf)
    rng = np.random.default_rng(3)
    lo, hi = robot.limit_arrays()
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    names = robot.point_names
    covered = set()
    for q in lo + rng.uniform(size=(3, robot.n_q)) * (hi - lo):
        values = dict(held) | dict(zip(robot.joint_names, q, strict=True))
        qp = pin.neutral(model)
        for jid in range(1, model.njoints):
            name = model.names[jid]
            if name in values:
                j = model.joints[jid]
                if j.nq == 2:
                    qp[j.idx_q : j.idx_q + 2] = [np.cos(values[name]), np.sin(values[name])]
                else:
                    qp[j.idx_q] = values[name]
        pin.forwardKinematics(model, pdata, qp)
        pin.updateFramePlacements(model, pdata)
        base_inv = np.linalg.inv(pdata.oMf[model.getFrameId(base)].homogeneous)
        pts = robot.points_np(q)
        shapes = {s["name"]: s for s in data["collision"]["body"]}
        for link in data["collision"]["arm_links"]:
            a, b = pts[names.index(link["from"])], pts[names.index(link["to"])]
            shapes[link["name"]] = {"a": a, "b": b, "radius": link["radius"]}
        for link in urdf_model.link_map.values():
            v = link_vertices(urdf_model, urdf, link)
            if v is None:
                continue
            pose = base_inv @ pdata.oMf[model.getFrameId(link.name)].homogeneous
            world = v @ pose[:3, :3].T + pose[:3, 3]
            s = shapes[link.name]
            a = np.asarray(s.get("a", s.get("center")), float)
            b = np.asarray(s.get("b", s.get("center")), float)
            assert len(outside(world, [(a, b, s["radius"] + 1e-9)])) == 0, link.name
            covered.add(link.name)
    assert covered == set(shapes)


def test_primitives_are_contained(tmp_path):
    urdf = _small_urdf(tmp_path, geometry=True)
    data = import_robot(urdf, base="base", tip="tool")
    path = _write(tmp_path, data, "small")
    robot = load_robot(path)
    rng = np.random.default_rng(0)
    # dense points on the true primitive surfaces (link frames; the links' frames are
    # those of the chain at q = 0, every origin without rotation)
    u = rng.normal(size=(4000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    sphere = 0.05 * u + np.array([0.0, 0.0, 0.3])  # link2, sphere at (0, 0, 0.3) in base
    phi = rng.uniform(0, 2 * np.pi, 4000)
    z = rng.uniform(-0.15, 0.15, 4000)
    cylinder = np.column_stack([0.04 * np.cos(phi), 0.04 * np.sin(phi), z + 0.15 + 0.1])
    corners = np.array([[x, y, zz] for x in (-0.2, 0.2) for y in (-0.1, 0.1) for zz in (0, 0.1)])
    pts = robot.points_np(np.zeros(robot.n_q))
    names = robot.point_names
    arm = {s["name"]: s for s in data["collision"]["arm_links"]}
    body = {s["name"]: s for s in data["collision"]["body"]}
    box = body["base"]
    a, b = np.array(box.get("a", box.get("center"))), np.array(box.get("b", box.get("center")))
    assert len(outside(corners, [(a, b, box["radius"])])) == 0
    for link, points in (("link1", cylinder), ("link2", sphere)):
        s = arm[link]
        a, b = pts[names.index(s["from"])], pts[names.index(s["to"])]
        assert len(outside(points, [(a, b, s["radius"])])) == 0, link
    # and the body model builds from the generic form
    model = collision_model(robot)
    assert model is not None and model.table_points == []
    assert np.isfinite(configuration_gap(robot, np.zeros(robot.n_q))).all()


# -- bad input: one line naming the element, and no file ---------------------------------------
def _collision(geometry: str, xyz: str) -> str:
    return f'<collision><origin xyz="{xyz}"/><geometry>{geometry}</geometry></collision>'


def _small_urdf(
    tmp_path: Path,
    joint2: str = "revolute",
    mesh: str | None = None,
    geometry: bool = False,
    broken: bool = False,
) -> Path:
    box = '<box size="0.4 0.2 0.1"/>'
    cylinder = '<cylinder radius="0.04" length="0.3"/>'
    geom_base = _collision(box, "0 0 0.05") if geometry else ""
    geom1 = _collision(cylinder, "0 0 0.15") if geometry else ""
    geom2 = _collision('<sphere radius="0.05"/>', "0 0 0") if geometry else ""
    if mesh is not None:
        geom2 = _collision(f'<mesh filename="{mesh}"/>', "0 0 0")
    limit = '<limit lower="-1.5" upper="1.5" effort="1" velocity="1"/>'
    text = f"""<?xml version="1.0"?>
<robot name="small">
  <link name="base">{geom_base}</link>
  <link name="link1">{geom1}</link>
  <link name="link2">{geom2}</link>
  <link name="tool"/>
  <link name="aside"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>{limit}
    <safety_controller soft_lower_limit="-1.4" soft_upper_limit="1.4" k_velocity="1"/></joint>
  <joint name="j2" type="{joint2}"><parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 1 0"/>{limit}</joint>
  <joint name="j3" type="fixed"><parent link="link2"/><child link="tool"/>
    <origin xyz="0.1 0 0"/></joint>
  <joint name="j4" type="fixed"><parent link="base"/><child link="aside"/>
    <origin xyz="0 0.5 0"/></joint>
</robot>
"""
    if broken:
        text = text.replace("</robot>", "")
    path = tmp_path / "small.urdf"
    path.write_text(text)
    return path


def test_small_robot_chain(tmp_path):
    urdf = _small_urdf(tmp_path)
    data = import_robot(urdf, base="base", tip="tool")
    assert [(e["name"], e["type"]) for e in data["chain"]] == [
        ("j1", "revolute"),
        ("j2", "revolute"),
        ("j3", "fixed"),
    ]
    assert data["chain"][0]["limits"] == [-1.4, 1.4]  # the soft limits
    assert data["chain"][1]["limits"] == [-1.5, 1.5]  # <limit>, no safety controller
    held = import_robot(urdf, base="base", tip="tool", fixed={"j2": 0.5})
    assert held["chain"][1]["type"] == "fixed" and held["chain"][1]["fixed_value"] == 0.5
    robot = load_robot(_write(tmp_path, held, "held"))
    tip = robot.points_np(np.array([0.0]))[-1]
    np.testing.assert_allclose(tip, [0.1 * np.cos(0.5), 0.0, 0.3 - 0.1 * np.sin(0.5)], atol=1e-12)


def _cli_error(capsys, tmp_path: Path, argv: list[str]) -> str:
    out = tmp_path / "out.json"
    rc = main(["robot", "import", *argv, "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc != 0
    assert not out.exists() and not out.with_name(out.name + ".tmp").exists()
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize(
    ("case", "argv", "needle"),
    [
        ("unparsable", ["--base", "base", "--tip", "tool"], "does not parse"),
        ("base", ["--base", "nowhere", "--tip", "tool"], "--base nowhere"),
        ("tip", ["--base", "base", "--tip", "nowhere"], "--tip nowhere"),
        ("below", ["--base", "link1", "--tip", "aside"], "not below --base link1"),
        ("floating", ["--base", "base", "--tip", "tool"], "'j2' is floating"),
        ("planar", ["--base", "base", "--tip", "tool"], "'j2' is planar"),
        ("prismatic", ["--base", "base", "--tip", "tool"], "'j2' is prismatic"),
        ("mesh", ["--base", "base", "--tip", "tool"], "'link2': mesh file"),
        ("plane", ["--base", "base", "--tip", "tool", "--plane", "5"], "--plane 5"),
        ("fixed_name", ["--base", "base", "--tip", "tool", "--fixed", "jx=0"], "--fixed jx"),
        ("fixed_value", ["--base", "base", "--tip", "tool", "--fixed", "j2=2"], "--fixed j2=2"),
        ("fixed_kind", ["--base", "base", "--tip", "tool", "--fixed", "j3=0"], "--fixed j3"),
        ("approach", ["--base", "base", "--tip", "tool", "--approach", "down"], "need --plane"),
        ("workspace", ["--base", "base", "--tip", "tool", "--workspace=0,1,0,1"], "--plane"),
        ("neutral", ["--base", "base", "--tip", "tool", "--neutral-at", "0,0"], "--workspace"),
        (
            "table",
            ["--base", "base", "--tip", "tool", "--plane", "0", "--table", "0.1"],
            "--table 0.1",
        ),
    ],
)
def test_bad_input(case, argv, needle, tmp_path, capsys):
    joint2 = {"floating": "floating", "planar": "planar", "prismatic": "prismatic"}.get(
        case, "revolute"
    )
    mesh = "meshes/missing.stl" if case == "mesh" else None
    urdf = _small_urdf(tmp_path, joint2=joint2, mesh=mesh, broken=case == "unparsable")
    err = _cli_error(capsys, tmp_path, [str(urdf), *argv])
    assert needle in err, err


def test_bad_input_real_urdfs(tmp_path, capsys):
    # the PR2: the torso is prismatic and must be held; the wrist's range is checked
    err = _cli_error(
        capsys,
        tmp_path,
        [str(PR2_URDF), "--base", "base_footprint", "--tip", "r_gripper_tool_frame"],
    )
    assert "'torso_lift_joint' is prismatic" in err
    err = _cli_error(
        capsys,
        tmp_path,
        [
            str(PR2_URDF),
            "--base",
            "base_footprint",
            "--tip",
            "r_gripper_tool_frame",
            "--fixed",
            "torso_lift_joint=0.5",
        ],
    )
    assert "--fixed torso_lift_joint=0.5: outside" in err
    err = _cli_error(
        capsys,
        tmp_path,
        [str(PR2_URDF), "--base", "r_gripper_tool_frame", "--tip", "base_footprint"],
    )
    assert "not below" in err
    # the Panda: a plane above its reach
    err = _cli_error(
        capsys,
        tmp_path,
        [str(PANDA_URDF), "--base", "panda_link0", "--tip", "panda_hand_tcp", "--plane", "2.0"],
    )
    assert "--plane 2: the tip cannot reach" in err
    with pytest.raises(RobotImportError, match="--tip panda_link0 is not below"):
        import_robot(PANDA_URDF, base="panda_link0", tip="panda_link0")


def test_cli_writes_a_loadable_file(tmp_path, capsys):
    out = tmp_path / "panda.json"
    argv = [
        "robot",
        "import",
        str(PANDA_URDF),
        "--base",
        "panda_link0",
        "--tip",
        "panda_hand_tcp",
        "--fixed",
        "panda_finger_joint1=0.02",
        "--fixed",
        "panda_finger_joint2=0.02",
        "--name",
        "panda",
        "--plane",
        "0.3",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    robot = load_robot(out)
    assert robot.name == "panda" and robot.kind == "urdf" and robot.n_q == 7
    assert robot.tool_plane_z == 0.3
    assert "wrote" in capsys.readouterr().err


def test_casadi_kinematics_match_numpy(panda):
    """The rotated origins and the attached points, in the CasADi model as in NumPy."""
    import casadi as ca

    _, robot = panda
    q = ca.SX.sym("q", robot.n_q)
    f = ca.Function("pts", [q], [ca.horzcat(*robot.points_ca(q)).T, robot.ee_ca(q)])
    rng = np.random.default_rng(5)
    for qv in rng.uniform(-1.0, 1.0, size=(5, robot.n_q)):
        pts, ee = f(qv)
        assert np.asarray(pts).shape == (len(robot.point_names), 3)
        np.testing.assert_allclose(np.asarray(pts), robot.points_np(qv), rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(ee).ravel(), robot.ee_np(qv), rtol=0, atol=1e-12)
