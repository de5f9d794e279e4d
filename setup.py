"""ament_python entry for colcon (``colcon build`` on a ROS 2 Jazzy/Kilted system).

The package metadata, dependencies and console scripts live in pyproject.toml; this file adds
what a ROS install needs besides: the ament index marker, package.xml and the config files
(``share/voxpose/config``, where ``voxpose_ros.runtime.config_path`` finds them when the
package is not run from its source tree).
"""

from glob import glob

from setuptools import setup
from setuptools.dist import Distribution

PACKAGE = "voxpose"


class ColconReadableDistribution(Distribution):
    """colcon-python-setup-py reads the distribution's attributes back with
    ``ast.literal_eval(repr(...))``; ``requires-python`` from pyproject.toml arrives as a
    ``SpecifierSet``, whose repr is not a literal, and colcon then fails to identify the
    package ("invalid syntax"). Keep it as the plain string it was written as."""

    def parse_config_files(self, *args, **kwargs):
        super().parse_config_files(*args, **kwargs)
        for obj in (self, self.metadata):
            if getattr(obj, "python_requires", None) is not None:
                obj.python_requires = str(obj.python_requires)


setup(
    distclass=ColconReadableDistribution,
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml") + glob("config/*.xml"))),
        (f"share/{PACKAGE}/urdf", sorted(glob("urdf/*.urdf"))),
    ],
)
