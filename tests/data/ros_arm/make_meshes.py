"""Write the STL meshes of the ROS-style test arm (tests/data/ros_arm); run once, committed.

Link shapes are plain cylinders in each link's frame, as exported from CAD (metres); the
visual meshes are finer than the collision ones, as in a ROS description package.
"""

from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent / "ros_arm_description" / "meshes"

#: link -> (radius, length, centre xyz, axis) of its cylinder
LINKS = {
    "base_link": (0.09, 0.12, (0, 0, 0.06), "z"),
    "link1": (0.075, 0.20, (0, 0.06, 0), "y"),
    "link2": (0.06, 0.48, (0, 0, 0.29), "z"),
    "link3": (0.045, 0.42, (0, 0, 0.26), "z"),
    "link4": (0.04, 0.10, (0, 0.05, 0), "y"),
    "link5": (0.04, 0.10, (0, 0, 0.05), "z"),
    "link6": (0.035, 0.06, (0, 0.03, 0), "y"),
}
ROT = {"z": np.eye(4), "y": trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])}


def main() -> None:
    for kind, sections in (("collision", 16), ("visual", 48)):
        (HERE / kind).mkdir(parents=True, exist_ok=True)
        for name, (r, length, centre, axis) in LINKS.items():
            m = trimesh.creation.cylinder(radius=r, height=length, sections=sections)
            m.apply_transform(ROT[axis])
            m.apply_translation(centre)
            m.export(HERE / kind / f"{name}.stl")


if __name__ == "__main__":
    main()
