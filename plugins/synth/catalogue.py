"""The arm catalogue: every robot arm whose URDF (or xacro) and meshes ship in an installed package.

Each :class:`ArmEntry` names a family (the maker's product line: what a held-out split leaves
out), the package and file it comes from, a home configuration (a mid-task pose with every
link above the base plane) and a size class. Joint limits and sizes are read from the URDF and
the posed mesh, never typed in (:func:`joint_limits`, :func:`arm_size`).

    python -m plugins.synth.catalogue            # the table: name, family, source, DOF, size

Sources: ``example-robot-data`` (cmeel prefix), ``pybullet_data`` (the ``pybullet`` wheel) and
``rtb-data`` (Robotics Toolbox data: ROS-Industrial KUKA KR and ABB URDFs/xacros, Puma 560,
Interbotix). No other installable package ships arm meshes in a form this project reads
without downloading at run time (robosuite and MuJoCo Menagerie ship MJCF, and the
``mujoco-menagerie`` and ``robot_descriptions`` packages fetch their models on first use).
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass

import numpy as np

from .robots import BUILTIN_ROBOTS, RobotSpec

__all__ = ["ArmEntry", "CATALOGUE", "families", "joint_limits", "arm_size", "SIZE_CLASSES"]

_ERD = "example-robot-data/robots"
_RTB = "xacro"

# Size classes by the height of the arm at its home pose (metres): what "large arms" splits select.
SIZE_CLASSES = {"small": (0.0, 0.7), "medium": (0.7, 1.4), "large": (1.4, np.inf)}


@dataclass(frozen=True)
class ArmEntry:
    """One arm of the catalogue.

    name:    registry name (``load_robot(name)``, ``DemoConfig.robot``, ``DatasetConfig.robots``).
    family:  the maker's product line; splits hold out whole families.
    model:   the maker's model name.
    spec:    URDF (or xacro), its package and the home configuration.
    wrist:   joints that a posed-arm draw moves twice as far (the hand's joints).
    fixed:   joints a posed-arm draw never moves (grippers, fingers).
    """

    name: str
    family: str
    model: str
    spec: RobotSpec
    wrist: tuple[str, ...] = ()
    fixed: tuple[str, ...] = ()

    @property
    def package(self) -> str:
        return self.spec.package or "file"


def _kuka_kr(name: str, model: str, folder: str, file: str, geometry: str = "visual",
             a2: float = -1.57, a3: float = 1.57) -> ArmEntry:
    # ROS-Industrial convention: a2 = -90 deg holds the upper arm upright, a3 = +90 deg the forearm level
    return ArmEntry(name, "kuka_kr", model,
                    RobotSpec(name, f"{_RTB}/kuka_description/{folder}/urdf/{file}", "rtb-data",
                              (("joint_a2", a2), ("joint_a3", a3), ("joint_a5", 0.8)), geometry),
                    wrist=("joint_a4", "joint_a5", "joint_a6"))


_UR_WRIST = ("wrist_1_joint", "wrist_2_joint", "wrist_3_joint")

_ENTRIES = [
    # --- example-robot-data -------------------------------------------------------------------
    ArmEntry("ur3", "ur", "Universal Robots UR3",
             RobotSpec("ur3", f"{_ERD}/ur_description/urdf/ur3_robot.urdf", "example-robot-data",
                       (("shoulder_pan_joint", -0.4), ("shoulder_lift_joint", -1.3), ("elbow_joint", 1.1),
                        ("wrist_1_joint", -1.4), ("wrist_2_joint", -1.57))), wrist=_UR_WRIST),
    ArmEntry("ur5", "ur", "Universal Robots UR5", BUILTIN_ROBOTS["ur5"], wrist=_UR_WRIST),
    ArmEntry("ur10", "ur", "Universal Robots UR10", BUILTIN_ROBOTS["ur10"], wrist=_UR_WRIST),
    ArmEntry("panda", "franka", "Franka Emika Panda", BUILTIN_ROBOTS["panda"],
             wrist=("panda_joint5", "panda_joint6", "panda_joint7"),
             fixed=("panda_finger_joint1", "panda_finger_joint2")),
    ArmEntry("xarm7", "xarm", "UFactory xArm 7", BUILTIN_ROBOTS["xarm7"], wrist=("joint5", "joint6", "joint7")),
    ArmEntry("kinova_jaco2", "kinova", "Kinova Jaco 2 (j2s6s200)",
             RobotSpec("kinova_jaco2", f"{_ERD}/kinova_description/robots/kinova.urdf", "example-robot-data",
                       (("j2s6s200_joint_2", 2.6), ("j2s6s200_joint_3", 1.6), ("j2s6s200_joint_5", 3.14))),
             wrist=("j2s6s200_joint_4", "j2s6s200_joint_5", "j2s6s200_joint_6"),
             fixed=("j2s6s200_joint_finger_1", "j2s6s200_joint_finger_2")),
    ArmEntry("unitree_z1", "unitree", "Unitree Z1",
             RobotSpec("unitree_z1", f"{_ERD}/z1_description/urdf/z1.urdf", "example-robot-data",
                       (("joint2", 1.2), ("joint3", -1.4), ("joint5", 0.3))),
             wrist=("joint4", "joint5", "joint6"), fixed=("jointGripper",)),
    ArmEntry("so100", "so_arm", "TheRobotStudio SO-ARM100",
             RobotSpec("so100", f"{_ERD}/so_arm_description/urdf/so100.urdf", "example-robot-data",
                       (("shoulder_lift", 1.5), ("elbow_flex", -1.5), ("wrist_flex", 0.5))),
             wrist=("wrist_flex", "wrist_roll"), fixed=("gripper",)),
    # --- pybullet_data ------------------------------------------------------------------------
    ArmEntry("kuka_iiwa", "kuka_iiwa", "KUKA LBR iiwa 7 R800", BUILTIN_ROBOTS["kuka_iiwa"],
             wrist=("lbr_iiwa_joint_5", "lbr_iiwa_joint_6", "lbr_iiwa_joint_7")),
    ArmEntry("xarm6", "xarm", "UFactory xArm 6",
             RobotSpec("xarm6", "xarm/xarm6_robot.urdf", "pybullet_data",
                       (("joint2", 0.3), ("joint3", -1.4), ("joint5", 1.0))),
             wrist=("joint4", "joint5", "joint6")),
    # --- rtb-data -----------------------------------------------------------------------------
    ArmEntry("kuka_iiwa14", "kuka_iiwa", "KUKA LBR iiwa 14 R820",
             RobotSpec("kuka_iiwa14", f"{_RTB}/kuka_description/kuka_lbr_iiwa/urdf/lbr_iiwa_14_r820.urdf", "rtb-data",
                       (("joint_a2", 0.6), ("joint_a4", -1.3), ("joint_a6", 0.9))),
             wrist=("joint_a5", "joint_a6", "joint_a7")),
    _kuka_kr("kuka_kr3", "KUKA KR 3 R540", "kuka_kr3", "kr3r540.xacro"),
    _kuka_kr("kuka_kr5_arc", "KUKA KR 5 arc", "kuka_kr5", "kr5_arc.xacro"),
    _kuka_kr("kuka_kr6_r900", "KUKA KR 6 R900 sixx", "kuka_kr6", "kr6r900sixx.xacro"),
    _kuka_kr("kuka_kr10", "KUKA KR 10 R1100 sixx", "kuka_kr10", "kr10r1100sixx.xacro"),
    _kuka_kr("kuka_kr16", "KUKA KR 16-2", "kuka_kr16", "kr16_2.urdf"),
    _kuka_kr("kuka_kr120", "KUKA KR 120 R2500 pro", "kuka_kr120", "kr120r2500pro.urdf"),
    _kuka_kr("kuka_kr150", "KUKA KR 150-2", "kuka_kr150", "kr150_2.xacro"),
    # its visual meshes are in another unit than its joints; the collision meshes match them
    _kuka_kr("kuka_kr210", "KUKA KR 210 L150", "kuka_kr210", "kr210l150.urdf", "collision", a2=0.0, a3=0.0),
    # rtb-data's "irb140" has a 3.3 m tall kinematic chain and meshes to match (the real IRB 140
    # is 0.8 m): a large ABB-style arm, named for what the file is.
    ArmEntry("abb_irb_large", "abb_irb", "ABB IRB (rtb-data irb140 file, 3.3 m)",
             RobotSpec("abb_irb_large", f"{_RTB}/abb_irb140_description/urdf/irb140.urdf", "rtb-data",
                       (("joint_2", 0.3), ("joint_3", 0.3), ("joint_5", 0.8))),
             wrist=("joint_4", "joint_5", "joint_6")),
    ArmEntry("puma560", "unimation", "Unimation PUMA 560",
             RobotSpec("puma560", f"{_RTB}/unimation_puma560_description/urdf/puma560_robot.urdf", "rtb-data",
                       (("j2", 0.3), ("j3", 0.5), ("j5", 0.6))),
             wrist=("j4", "j5", "j6")),
    ArmEntry("vx300s", "interbotix", "Trossen Interbotix ViperX 300 S",
             RobotSpec("vx300s", f"{_RTB}/trossen_descriptions/urdf/vx300s.urdf.xacro", "rtb-data",
                       (("shoulder", -0.6), ("elbow", 0.3), ("wrist_angle", 0.6))),
             wrist=("forearm_roll", "wrist_angle", "wrist_rotate"),
             fixed=("gripper", "left_finger", "right_finger")),
    ArmEntry("wx250s", "interbotix", "Trossen Interbotix WidowX 250 S",
             RobotSpec("wx250s", f"{_RTB}/trossen_descriptions/urdf/wx250s.urdf.xacro", "rtb-data",
                       (("shoulder", -0.6), ("elbow", 0.3), ("wrist_angle", 0.6))),
             wrist=("forearm_roll", "wrist_angle", "wrist_rotate"),
             fixed=("gripper", "left_finger", "right_finger")),
    ArmEntry("al5d", "lynxmotion", "Lynxmotion AL5D",
             RobotSpec("al5d", f"{_RTB}/lynxmotion_al5d_description/urdf/al5d_robot.urdf", "rtb-data",
                       (("j2", 0.5), ("j3", -0.8), ("j4", 0.5))),
             wrist=("j4",)),
]

CATALOGUE: dict[str, ArmEntry] = {entry.name: entry for entry in _ENTRIES}


def families() -> dict[str, list[str]]:
    """Family name -> the catalogue names of its arms, in catalogue order."""
    out: dict[str, list[str]] = {}
    for entry in _ENTRIES:
        out.setdefault(entry.family, []).append(entry.name)
    return out


@functools.lru_cache(maxsize=None)
def joint_limits(name: str) -> dict[str, tuple[float, float]]:
    """Actuated joint -> (lower, upper) from the URDF (rad, or m for prismatic joints); a
    continuous joint, or one without limits, gets (-pi, pi) around 0."""
    from .articulation import arm_model

    model = arm_model(CATALOGUE[name].spec)
    return dict(zip(model.joint_names, map(tuple, model.limits.tolist())))


@functools.lru_cache(maxsize=None)
def arm_size(name: str) -> dict[str, float]:
    """``height`` and ``radius`` (bounding circle about the base axis) of the arm at its home pose,
    and ``span`` (farthest surface point from the base origin at q = 0, the arm stretched out for
    most URDFs), metres, from the meshes themselves."""
    from .articulation import arm_model

    model = arm_model(CATALOGUE[name].spec)
    home, _ = model.mesh(model.home)
    zero, _ = model.mesh(np.zeros(len(model.joint_names)))
    return {"height": float(home[:, 2].max()), "radius": float(np.linalg.norm(home[:, :2], axis=1).max()),
            "span": float(np.linalg.norm(zero, axis=1).max())}


def size_class(name: str) -> str:
    height = arm_size(name)["height"]
    return next(label for label, (low, high) in SIZE_CLASSES.items() if low <= height < high)


def main(argv: list[str] | None = None) -> int:
    print(f"{'name':15} {'family':11} {'package':18} {'dof':>3} {'height':>6} {'radius':>6} {'span':>5}  model")
    for entry in _ENTRIES:
        try:
            limits, size = joint_limits(entry.name), arm_size(entry.name)
        except ValueError as error:
            print(f"{entry.name:15} {entry.family:11} {entry.package:18} not loadable: {error}")
            continue
        print(f"{entry.name:15} {entry.family:11} {entry.package:18} {len(limits):3d} {size['height']:6.2f} "
              f"{size['radius']:6.2f} {size['span']:5.2f}  {entry.model} ({size_class(entry.name)})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
