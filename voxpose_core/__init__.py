"""voxpose_core: markerless motion capture from voxels (Sun et al., BMVC 2006).

Pure numpy/scipy/opencv; no ROS imports anywhere in this package.
"""

__version__ = "0.1.0"
