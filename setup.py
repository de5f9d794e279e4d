"""ament_python entry for colcon (``colcon build`` on a ROS 2 Jazzy/Kilted system).

The package metadata, dependencies and console scripts live in pyproject.toml; this file adds
what a ROS install needs besides: the ament index marker, package.xml and the config files
(``share/voxpose/config``, where ``voxpose_ros.runtime.config_path`` finds them when the
package is not run from its source tree).
"""

from glob import glob

from setuptools import setup

PACKAGE = "voxpose"

setup(
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml") + glob("config/*.xml"))),
        (f"share/{PACKAGE}/urdf", sorted(glob("urdf/*.urdf"))),
    ],
)
