"""The robot and task-object description files in ``models/``, and their dimensions (R32:
FR3 + Robotiq 2F-85 + OnRobot HEX-E, modelled from their public data).

The files are committed; the task code imports the dimensions from here, so the two cannot
disagree. Regenerate the files after changing a parameter:

    python scripts/generate_models.py

Sources of the robot numbers (facts, not code, taken from them):
- FR3 kinematics: Franka's published Craig-convention DH table (docs "Robot and interface
  specifications"): d1 = 0.333, d3 = 0.316, a4 = 0.0825, a5 = -0.0825, d5 = 0.384, a7 = 0.088,
  flange d = 0.107 (m); the same joint origins as frankaemika/franka_description.
- FR3 joint position / velocity / torque limits: frankaemika/franka_description
  robots/fr3/joint_limits.yaml (identical to the FR3 datasheet).
- FR3 link masses, centres of mass and inertias: frankaemika/franka_description
  robots/fr3/inertials.yaml.
- Reflected rotor inertia: Franka publishes no rotor data; 0.1 kg m^2 on the 87 N m joints and
  0.05 kg m^2 on the 12 N m joints (rotor inertia x gear ratio^2, the order of magnitude used by
  the MuJoCo Menagerie Franka models as joint armature). Without it explicit torque control at a
  2 ms step is unstable on the light wrist links (DESIGN.md).
- Gripper: Robotiq 2F-85 datasheet: 85 mm stroke, 0.925 kg, grip force 20-235 N, fingers
  coupled. Sensor: OnRobot HEX-E datasheet: 0.347 kg, diameter 71 mm, height 50 mm.
"""

from __future__ import annotations

import math
from pathlib import Path

MODELS = Path(__file__).resolve().parents[1] / "models"
FR3_URDF = MODELS / "fr3/fr3.urdf"
TOOL_URDF = MODELS / "tool/hexe_2f85.urdf"

# (origin xyz, origin rpy) of joint i in the frame of link i-1.
FR3_JOINTS = [
    ((0, 0, 0.333), (0, 0, 0)),
    ((0, 0, 0), (-math.pi / 2, 0, 0)),
    ((0, -0.316, 0), (math.pi / 2, 0, 0)),
    ((0.0825, 0, 0), (math.pi / 2, 0, 0)),
    ((-0.0825, 0.384, 0), (-math.pi / 2, 0, 0)),
    ((0, 0, 0), (math.pi / 2, 0, 0)),
    ((0.088, 0, 0), (math.pi / 2, 0, 0)),
]
FR3_FLANGE = (0, 0, 0.107)
FR3_LIMITS = [  # lower, upper (rad), velocity (rad/s), effort (N m)
    (-2.7437, 2.7437, 2.62, 87.0),
    (-1.7837, 1.7837, 2.62, 87.0),
    (-2.9007, 2.9007, 2.62, 87.0),
    (-3.0421, -0.1518, 2.62, 87.0),
    (-2.8065, 2.8065, 5.26, 12.0),
    (0.5445, 4.5169, 4.18, 12.0),
    (-3.0159, 3.0159, 5.26, 12.0),
]
FR3_INERTIALS = [  # mass, com, (ixx, ixy, ixz, iyy, iyz, izz)
    (2.3966, (-0.0172, 0.0004, 0.0745), (0.0090, 0.0, 0.0020, 0.0115, 0.0, 0.0085)),
    (2.9274653454, (0.0000004128, -0.0181251324, -0.0386035970),
     (0.023927316485107913, 1.3317903455714081e-05, -0.00011404774918616684,
      0.0224821613275756, -0.0019950320628240115, 0.006350098258530016)),
    (2.9355370338, (0.0031828864, -0.0743221644, 0.0088146084),
     (0.041938946257609425, 0.00020257331521090626, 0.004077784227179924,
      0.02514514885014724, -0.0042252158006570156, 0.06170214472888839)),
    (2.2449013699, (0.0407015686, -0.0048200565, -0.0289730823),
     (0.02410142547240885, 0.002404694559042109, -0.002856269270114313,
      0.01974053266708178, -0.002104212683891874, 0.019044494482244823)),
    (2.6155955791, (-0.0459100965, 0.0630492960, -0.0085187868),
     (0.03452998321913202, 0.01322552265982813, 0.01015142998484113,
      0.028881621933049058, -0.0009762833870704552, 0.04125471171146641)),
    (2.3271207594, (-0.0016039605, 0.0292536262, -0.0972965990),
     (0.051610278463662895, -0.005715173387783472, -0.0035673167625872135,
      0.04787729713371481, 0.010673985108535986, 0.016423625579357254)),
    (1.8170376524, (0.0597131221, -0.0410294666, -0.0101692726),
     (0.005412333594383447, 0.006193456360285834, 0.0014219289306117652,
      0.014058329545509979, -0.0013140753741120031, 0.016080817924212554)),
    (0.6271432862, (0.0045225817, 0.0086261921, -0.0161633251),
     (0.00021092389150104718, -2.433299114461931e-05, 4.564480393778983e-05,
      0.00017718568002411474, 8.744070223226438e-05, 5.993190599659971e-05)),
]
GEAR_RATIO = 100.0
REFLECTED_INERTIA = [0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05]
# Visual capsules (cylinder radius, length, xyz, rpy) per link, in link frames.
FR3_VISUALS = [
    (0.09, 0.15, (0, 0, 0.075), (0, 0, 0)),
    (0.065, 0.22, (0, 0, -0.1), (0, 0, 0)),
    (0.065, 0.16, (0, -0.05, 0), (math.pi / 2, 0, 0)),
    (0.06, 0.2, (0, 0, -0.1), (0, 0, 0)),
    (0.06, 0.16, (0, 0.05, 0), (math.pi / 2, 0, 0)),
    (0.055, 0.3, (0, 0.03, -0.13), (0, 0, 0)),
    (0.05, 0.13, (0.04, 0, 0), (0, math.pi / 2, 0)),
    (0.045, 0.1, (0, 0, 0.05), (0, 0, 0)),
]


def _v(xs) -> str:
    return " ".join(f"{x:.10g}" for x in xs)


def _inertial(mass, com, inertia) -> str:
    ixx, ixy, ixz, iyy, iyz, izz = inertia
    return (
        f'    <inertial><origin xyz="{_v(com)}" rpy="0 0 0"/><mass value="{mass:.10g}"/>\n'
        f'      <inertia ixx="{ixx:.10g}" ixy="{ixy:.10g}" ixz="{ixz:.10g}" iyy="{iyy:.10g}" '
        f'iyz="{iyz:.10g}" izz="{izz:.10g}"/></inertial>\n'
    )


def fr3_urdf() -> str:
    out = [
        '<?xml version="1.0"?>\n',
        "<!-- Franka Research 3 arm, generated by scripts/generate_models.py.\n"
        "     Kinematics: Franka DH table; limits: franka_description fr3/joint_limits.yaml;\n"
        "     inertials: franka_description fr3/inertials.yaml; reflected rotor inertia:\n"
        "     estimate, see the script's docstring. Visual geometry is approximate; the arm\n"
        "     links carry no collision geometry (only the tool and objects make contact). -->\n",
        '<robot name="fr3" xmlns:drake="http://drake.mit.edu">\n',
    ]
    for i in range(8):
        mass, com, inertia = FR3_INERTIALS[i]
        r, length, xyz, rpy = FR3_VISUALS[i]
        out.append(f'  <link name="fr3_link{i}">\n')
        out.append(_inertial(mass, com, inertia))
        out.append(
            f'    <visual><origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/><geometry>'
            f'<cylinder radius="{r}" length="{length}"/></geometry>'
            f'<material name="fr3_white"><color rgba="0.92 0.92 0.92 1"/></material></visual>\n'
        )
        out.append("  </link>\n")
    out.append('  <link name="fr3_link8"/>\n')
    for i, ((xyz, rpy), (lo, hi, vel, eff)) in enumerate(
            zip(FR3_JOINTS, FR3_LIMITS, strict=True), 1):
        out.append(
            f'  <joint name="fr3_joint{i}" type="revolute">\n'
            f'    <parent link="fr3_link{i - 1}"/><child link="fr3_link{i}"/>\n'
            f'    <origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/><axis xyz="0 0 1"/>\n'
            f'    <limit lower="{lo}" upper="{hi}" velocity="{vel}" effort="{eff}"/>\n'
            f'    <dynamics damping="0.0" friction="0.0"/>\n'
            "  </joint>\n"
            f'  <transmission name="fr3_tr{i}"><type>transmission_interface/SimpleTransmission'
            f'</type>\n    <joint name="fr3_joint{i}"><hardwareInterface>EffortJointInterface'
            f'</hardwareInterface></joint>\n    <actuator name="fr3_motor{i}">\n'
            f'      <drake:rotor_inertia value="{REFLECTED_INERTIA[i - 1] / GEAR_RATIO**2:.6g}"/>\n'
            f'      <drake:gear_ratio value="{GEAR_RATIO:g}"/>\n'
            "    </actuator>\n  </transmission>\n"
        )
    out.append(
        '  <joint name="fr3_joint8" type="fixed"><parent link="fr3_link7"/>'
        f'<child link="fr3_link8"/><origin xyz="{_v(FR3_FLANGE)}" rpy="0 0 0"/></joint>\n'
    )
    out.append("</robot>\n")
    return "".join(out)


# ---------------------------------------------------------------------------------------------
# Tool: HEX-E-like sensor + Robotiq-2F-85-like gripper, one URDF. The sensor body is welded to
# the flange by the station; the fixed joint `hexe_measurement` between sensor and gripper is the
# measuring weld whose reaction force is the F/T reading.
SENSOR_HEIGHT = 0.05
GRIPPER_BODY_LENGTH = 0.10
FINGER_LENGTH = 0.06
PAD = (0.022, 0.006, 0.03)  # x (width), y (thickness), z (length) of each fingertip pad
TCP_OFFSET = GRIPPER_BODY_LENGTH + FINGER_LENGTH - PAD[2] / 2  # from gripper base
MAX_HALF_WIDTH = 0.0425  # 85 mm stroke, two coupled fingers
FINGER_GAINS = (20000.0, 100.0)  # implicit PD (N/m, N s/m); effort limit below sets grip force
GRIP_FORCE = 40.0  # N per finger when closed on an object


def _pad_collision(sign: int) -> str:
    return (
        f'    <collision name="pad"><origin xyz="0 {sign * PAD[1] / 2:.6g} '
        f'{FINGER_LENGTH - PAD[2] / 2:.6g}" rpy="0 0 0"/>\n'
        f'      <geometry><box size="{_v(PAD)}"/></geometry>\n'
        "      <drake:proximity_properties><drake:rigid_hydroelastic/>\n"
        '        <drake:hunt_crossley_dissipation value="5"/>\n'
        '        <drake:mu_dynamic value="1.0"/><drake:mu_static value="1.0"/>\n'
        "      </drake:proximity_properties></collision>\n"
    )


def tool_urdf() -> str:
    finger_links = []
    for name, sign in (("left_finger", 1), ("right_finger", -1)):
        finger_links.append(
            f'  <link name="{name}">\n'
            + _inertial(0.05, (0, sign * 0.011, FINGER_LENGTH / 2),
                        (2e-5, 0, 0, 2e-5, 0, 5e-6))
            + f'    <visual><origin xyz="0 {sign * 0.011:.6g} {FINGER_LENGTH / 2:.6g}"/>'
            f'<geometry><box size="0.02 0.01 {FINGER_LENGTH}"/></geometry>'
            '<material name="finger"><color rgba="0.15 0.15 0.15 1"/></material></visual>\n'
            + f'    <visual><origin xyz="0 {sign * PAD[1] / 2:.6g} '
            f'{FINGER_LENGTH - PAD[2] / 2:.6g}"/><geometry><box size="{_v(PAD)}"/></geometry>'
            '<material name="pad"><color rgba="0.3 0.3 0.35 1"/></material></visual>\n'
            + _pad_collision(sign)
            + "  </link>\n"
            f'  <joint name="{name}_joint" type="prismatic">\n'
            f'    <parent link="gripper_base"/><child link="{name}"/>\n'
            f'    <origin xyz="0 0 {GRIPPER_BODY_LENGTH}" rpy="0 0 0"/>'
            f'<axis xyz="0 {sign} 0"/>\n'
            f'    <limit lower="0" upper="{MAX_HALF_WIDTH}" velocity="0.15" '
            f'effort="{GRIP_FORCE}"/>\n'
            "  </joint>\n"
            f'  <transmission name="{name}_tr"><type>transmission_interface/SimpleTransmission'
            f'</type>\n    <joint name="{name}_joint"><hardwareInterface>EffortJointInterface'
            f'</hardwareInterface></joint>\n    <actuator name="{name}_motor">\n'
            f'      <drake:controller_gains p="{FINGER_GAINS[0]:g}" d="{FINGER_GAINS[1]:g}"/>\n'
            "    </actuator>\n  </transmission>\n"
        )
    return (
        '<?xml version="1.0"?>\n'
        "<!-- HEX-E-like wrist F/T sensor + Robotiq-2F-85-like parallel gripper, generated by\n"
        "     scripts/generate_models.py (datasheet masses and sizes, see its docstring).\n"
        "     Frames: z points out of the flange; the fingers close along y. The TCP frame is\n"
        "     midway between the fingertip pads. -->\n"
        '<robot name="tool" xmlns:drake="http://drake.mit.edu">\n'
        '  <link name="hexe_sensor">\n'
        + _inertial(0.347, (0, 0, SENSOR_HEIGHT / 2), (1.4e-4, 0, 0, 1.4e-4, 0, 2.2e-4))
        + f'    <visual><origin xyz="0 0 {SENSOR_HEIGHT / 2}"/><geometry>'
        f'<cylinder radius="0.0355" length="{SENSOR_HEIGHT}"/></geometry>'
        '<material name="hexe"><color rgba="0.55 0.57 0.6 1"/></material></visual>\n'
        "  </link>\n"
        '  <link name="gripper_base">\n'
        + _inertial(0.825, (0, 0, 0.05), (1.2e-3, 0, 0, 1.0e-3, 0, 6e-4))
        + f'    <visual><origin xyz="0 0 {GRIPPER_BODY_LENGTH / 2}"/><geometry>'
        f'<box size="0.075 0.11 {GRIPPER_BODY_LENGTH}"/></geometry>'
        '<material name="robotiq"><color rgba="0.12 0.12 0.12 1"/></material></visual>\n'
        "  </link>\n"
        '  <joint name="hexe_measurement" type="fixed"><parent link="hexe_sensor"/>'
        f'<child link="gripper_base"/><origin xyz="0 0 {SENSOR_HEIGHT}" rpy="0 0 0"/></joint>\n'
        + "".join(finger_links)
        + "</robot>\n"
    )


# ---------------------------------------------------------------------------------------------
# Task objects (SDFormat). Static fixtures are welded by the task; movable objects are free.
def _box_collision(name, size, xyz, props, rpy=(0, 0, 0)) -> str:
    return (
        f'      <collision name="{name}"><pose>{_v(xyz)} {_v(rpy)}</pose>'
        f"<geometry><box><size>{_v(size)}</size></box></geometry>{props}</collision>\n"
    )


def _box_visual(name, size, xyz, rgba, rpy=(0, 0, 0)) -> str:
    return (
        f'      <visual name="{name}"><pose>{_v(xyz)} {_v(rpy)}</pose>'
        f"<geometry><box><size>{_v(size)}</size></box></geometry>"
        f"<material><diffuse>{_v(rgba)}</diffuse></material></visual>\n"
    )


def _props(kind: str, modulus: float | None = None, mu: float = 0.5,
           hint: float | None = None, dissipation: float = 5.0) -> str:
    body = f"<drake:{kind}_hydroelastic/>"
    if modulus is not None:
        body += f"<drake:hydroelastic_modulus>{modulus:g}</drake:hydroelastic_modulus>"
    if hint is not None:
        body += f"<drake:mesh_resolution_hint>{hint:g}</drake:mesh_resolution_hint>"
    body += (
        f"<drake:hunt_crossley_dissipation>{dissipation:g}</drake:hunt_crossley_dissipation>"
        f"<drake:mu_dynamic>{mu:g}</drake:mu_dynamic><drake:mu_static>{mu:g}</drake:mu_static>"
    )
    return f"<drake:proximity_properties>{body}</drake:proximity_properties>"


def _inertial_sdf(mass, size) -> str:
    x, y, z = size
    return (
        f"      <inertial><mass>{mass:g}</mass><inertia>"
        f"<ixx>{mass * (y * y + z * z) / 12:.6g}</ixx><iyy>{mass * (x * x + z * z) / 12:.6g}</iyy>"
        f"<izz>{mass * (x * x + y * y) / 12:.6g}</izz><ixy>0</ixy><ixz>0</ixz><iyz>0</iyz>"
        "</inertia></inertial>\n"
    )


def _sdf(model: str, link: str, body: str, static_comment: str) -> str:
    return (
        '<?xml version="1.0"?>\n'
        f"<!-- {static_comment} Generated by scripts/generate_models.py. -->\n"
        '<sdf version="1.9" xmlns:drake="http://drake.mit.edu">\n'
        f'  <model name="{model}">\n    <link name="{link}">\n{body}    </link>\n'
        "  </model>\n</sdf>\n"
    )


# Plug insertion: a 20 mm square plug in a 21 mm square socket (0.5 mm clearance a side), 25 mm
# deep, stiff enough (E = 1e9 on the plug, rigid socket) to jam when misaligned. The entry has
# the 1 mm x 45 deg chamfer of a real socket (issue 10, deliverable 5; docs/prior.md, "Task
# geometry"): the top opening is 23 mm, the hole 21 mm from 1 mm below the top.
PLUG = (0.02, 0.02, 0.06)
PLUG_GRIP_LENGTH = 0.025  # m of rubber grip at the top of the plug
PLUG_GRIP_PROUD = 0.0002  # m the grip stands proud of the core on each side
SOCKET_HOLE = 0.021
SOCKET_DEPTH = 0.025
SOCKET_OUTER = 0.07
SOCKET_CHAMFER = 0.001  # m, 45 deg, on each side of the opening
# Ring-on-peg: a 12-sided ring (inner apothem 11 mm) on a 20 mm diameter peg, 40 mm tall.
PEG_RADIUS = 0.010
PEG_HEIGHT = 0.04
RING_INNER = 0.011
RING_OUTER = 0.022
RING_HEIGHT = 0.012
RING_SIDES = 12
RING_GRIP_PATCH = 0.001  # m the grip patches stand proud of the outer faces
# Wiping: an eraser block with a soft felt face.
ERASER = (0.06, 0.04, 0.045)
BOARD = (0.40, 0.50, 0.01)


def plug_sdf() -> str:
    """Stiff core for the insertion (E = 1e9, jams when misaligned) and a rubber grip at the
    top that the rigid finger pads hold: a compliant patch is what gives a pinch grasp its
    torsional friction."""
    body = _inertial_sdf(0.04, PLUG)
    core = (PLUG[0], PLUG[1], PLUG[2] - PLUG_GRIP_LENGTH)
    grip = (PLUG[0] + 2 * PLUG_GRIP_PROUD, PLUG[1] + 2 * PLUG_GRIP_PROUD, PLUG_GRIP_LENGTH)
    # Plug frame: origin at the centre, +z from the grip towards the tip (down when held).
    z_core = PLUG[2] / 2 - core[2] / 2
    z_grip = -PLUG[2] / 2 + grip[2] / 2
    body += _box_collision("core", core, (0, 0, z_core), _props("compliant", 1e9, mu=0.3))
    body += _box_visual("core", core, (0, 0, z_core), (0.9, 0.55, 0.1, 1))
    body += _box_collision("grip", grip, (0, 0, z_grip), _props("compliant", 5e7, mu=0.8))
    body += _box_visual("grip", grip, (0, 0, z_grip), (0.15, 0.15, 0.15, 1))
    return _sdf("plug", "plug", body, "Square plug; origin at its centre, tip at +z.")


def socket_chamfer_obj() -> str:
    """One mitred quarter of the socket's top rim, on the +x side of the opening (socket frame,
    hole bottom at the origin): the wall's top SOCKET_CHAMFER, its inner face at 45 deg. Convex,
    so Drake uses it as a rigid hydroelastic convex hull; the four quarters are this piece
    turned by 0, 90, 180 and 270 deg. Flat-shaded (one normal per face) for the renderer."""
    h, o, c, top = SOCKET_HOLE / 2, SOCKET_OUTER / 2, SOCKET_CHAMFER, SOCKET_DEPTH
    bottom = top - c
    v = [(h, -h, bottom), (h, h, bottom), (o, o, bottom), (o, -o, bottom),
         (h + c, -(h + c), top), (h + c, h + c, top), (o, o, top), (o, -o, top)]
    # Counter-clockwise seen from outside, so each face's normal points out of the piece.
    faces = [(0, 1, 2, 3), (7, 6, 5, 4), (4, 5, 1, 0), (6, 7, 3, 2), (5, 6, 2, 1),
             (7, 4, 0, 3)]
    out = ["# Mitred quarter of the socket's chamfered rim. Generated by "
           "scripts/generate_models.py.\n"]
    out += [f"v {_v(p)}\n" for p in v]
    for face in faces:
        a, b, d = (v[i] for i in face[:3])
        u, w = [b[i] - a[i] for i in range(3)], [d[i] - a[i] for i in range(3)]
        n = (u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0])
        norm = math.sqrt(sum(x * x for x in n))
        out.append(f"vn {_v([x / norm + 0.0 for x in n])}\n")
    for k, face in enumerate(faces, start=1):
        out.append("f " + " ".join(f"{i + 1}//{k}" for i in face) + "\n")
    return "".join(out)


def socket_sdf() -> str:
    wall = (SOCKET_OUTER - SOCKET_HOLE) / 2
    off = SOCKET_HOLE / 2 + wall / 2
    straight = SOCKET_DEPTH - SOCKET_CHAMFER  # the walls below the chamfered rim
    rigid = _props("rigid", mu=0.3)
    colour = (0.2, 0.25, 0.6, 1)
    body = _inertial_sdf(1.0, (SOCKET_OUTER, SOCKET_OUTER, SOCKET_DEPTH))
    walls = [
        ((wall, SOCKET_OUTER, straight), (off, 0)),
        ((wall, SOCKET_OUTER, straight), (-off, 0)),
        ((SOCKET_HOLE, wall, straight), (0, off)),
        ((SOCKET_HOLE, wall, straight), (0, -off)),
    ]
    for k, (size, (x, y)) in enumerate(walls):
        xyz = (x, y, straight / 2)
        body += _box_collision(f"wall{k}", size, xyz, rigid)
        body += _box_visual(f"wall{k}", size, xyz, colour)
    mesh = "<geometry><mesh><uri>socket_chamfer.obj</uri>{}</mesh></geometry>"
    for k in range(4):
        pose = f"<pose>0 0 0 0 0 {k * math.pi / 2:.10g}</pose>"
        body += (f'      <collision name="rim{k}">{pose}'
                 f'{mesh.format("<drake:declare_convex/>")}{rigid}</collision>\n')
        body += (f'      <visual name="rim{k}">{pose}{mesh.format("")}'
                 f"<material><diffuse>{_v(colour)}</diffuse></material></visual>\n")
    floor = (SOCKET_OUTER, SOCKET_OUTER, 0.004)
    body += _box_collision("floor", floor, (0, 0, -0.002), rigid)
    body += _box_visual("floor", floor, (0, 0, -0.002), colour)
    return _sdf("socket", "socket", body,
                "Square socket, hole bottom at the origin, opening up (+z), chamfered entry.")


def peg_sdf() -> str:
    base = (0.03, 0.03, 0.01)  # small enough for the fingers to pass beside it
    body = _inertial_sdf(1.0, base)
    body += _box_collision("base", base, (0, 0, -0.005), _props("compliant", 1e9, mu=0.4))
    body += _box_visual("base", base, (0, 0, -0.005), (0.35, 0.35, 0.38, 1))
    body += (
        f'      <collision name="peg"><pose>0 0 {PEG_HEIGHT / 2} 0 0 0</pose><geometry>'
        f"<cylinder><radius>{PEG_RADIUS}</radius><length>{PEG_HEIGHT}</length></cylinder>"
        f"</geometry>{_props('compliant', 1e9, mu=0.3, hint=0.004)}</collision>\n"
        f'      <visual name="peg"><pose>0 0 {PEG_HEIGHT / 2} 0 0 0</pose><geometry>'
        f"<cylinder><radius>{PEG_RADIUS}</radius><length>{PEG_HEIGHT}</length></cylinder>"
        "</geometry><material><diffuse>0.7 0.7 0.72 1</diffuse></material></visual>\n"
    )
    return _sdf("peg", "peg", body, "Peg on a base plate; base top at the origin.")


def ring_sdf() -> str:
    mid = (RING_INNER + RING_OUTER) / 2
    radial = RING_OUTER - RING_INNER
    side = 2 * RING_OUTER * math.tan(math.pi / RING_SIDES)
    body = _inertial_sdf(0.03, (2 * RING_OUTER, 2 * RING_OUTER, RING_HEIGHT))
    # Rigid ring on a compliant peg; the two faces the fingers hold carry thin compliant grip
    # patches, so every contact pair is compliant-rigid (a compliant-compliant pair costs
    # several times the step time, a rigid-rigid one falls back to a single point).
    rigid = _props("rigid", mu=0.6)
    for k in range(RING_SIDES):
        a = 2 * math.pi * k / RING_SIDES
        xyz = (mid * math.cos(a), mid * math.sin(a), 0)
        rpy = (0, 0, a)
        size = (radial, side, RING_HEIGHT)
        body += _box_collision(f"seg{k}", size, xyz, rigid, rpy)
        body += _box_visual(f"seg{k}", size, xyz, (0.85, 0.15, 0.15, 1), rpy)
    for sign in (1, -1):
        xyz = (0, sign * (RING_OUTER + RING_GRIP_PATCH / 2 - 0.001), 0)
        size = (side, RING_GRIP_PATCH + 0.002, RING_HEIGHT)
        body += _box_collision(f"grip{'+' if sign > 0 else '-'}", size, xyz,
                               _props("compliant", 5e7, mu=0.8))
    return _sdf("ring", "ring", body, "12-sided ring; origin at its centre.")


def eraser_sdf() -> str:
    felt = (ERASER[0], ERASER[1], 0.006)
    block = (ERASER[0], ERASER[1], ERASER[2] - felt[2])
    body = _inertial_sdf(0.05, ERASER)
    # The eraser frame's +z points from the handle into the felt (like the TCP's approach
    # axis when held), so the felt face is at +z.
    zf = ERASER[2] / 2 - felt[2] / 2
    zb = zf - felt[2] / 2 - block[2] / 2
    body += _box_collision("felt", felt, (0, 0, zf), _props("compliant", 2e6, mu=0.35,
                                                              dissipation=10))
    body += _box_visual("felt", felt, (0, 0, zf), (0.3, 0.3, 0.3, 1))
    body += _box_collision("block", block, (0, 0, zb), _props("compliant", 1e8, mu=0.8))
    body += _box_visual("block", block, (0, 0, zb), (0.1, 0.45, 0.85, 1))
    return _sdf("eraser", "eraser", body,
                "Whiteboard eraser; origin at its centre, felt face at +z.")


def board_sdf() -> str:
    body = _inertial_sdf(2.0, BOARD)
    xyz = (0, 0, -BOARD[2] / 2)
    body += _box_collision("board", BOARD, xyz, _props("rigid", mu=0.35))
    body += _box_visual("board", BOARD, xyz, (0.97, 0.97, 0.97, 1))
    return _sdf("whiteboard", "whiteboard", body, "Whiteboard; writing surface at the origin.")


def table_sdf() -> str:
    size = (1.4, 1.4, 0.05)
    body = _inertial_sdf(20.0, size)
    xyz = (0.3, 0, -size[2] / 2 - 0.0005)
    body += _box_collision("top", size, xyz, _props("rigid", mu=0.5))
    body += _box_visual("top", size, xyz, (0.55, 0.42, 0.3, 1))
    return _sdf("table", "table", body, "Table; top surface 0.5 mm below the robot base plane.")


FILES = {
    "fr3/fr3.urdf": fr3_urdf,
    "tool/hexe_2f85.urdf": tool_urdf,
    "objects/plug.sdf": plug_sdf,
    "objects/socket.sdf": socket_sdf,
    "objects/socket_chamfer.obj": socket_chamfer_obj,
    "objects/peg.sdf": peg_sdf,
    "objects/ring.sdf": ring_sdf,
    "objects/eraser.sdf": eraser_sdf,
    "objects/whiteboard.sdf": board_sdf,
    "objects/table.sdf": table_sdf,
}


def write_all() -> list[Path]:
    written = []
    for rel, make in FILES.items():
        path = MODELS / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(make())
        written.append(path)
    return written


def object_path(name: str) -> Path:
    return MODELS / "objects" / f"{name}.sdf"
