"""The voxel grid shared by the carver, the descriptors and the messages."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class VoxelGrid:
    """An occupancy grid on a regular lattice.

    Parameters
    ----------
    origin : ndarray of shape (3,)
        World position (metres) of the *centre* of voxel (0, 0, 0).
    voxel_size : float
        Edge length l of a voxel in metres.
    occupancy : ndarray of shape (nx, ny, nz), bool
        True where the voxel is inside the visual hull. Axis 0 is world x, 1 is y, 2 is z.
    """

    origin: np.ndarray
    voxel_size: float
    occupancy: np.ndarray

    def __post_init__(self):
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        self.voxel_size = float(self.voxel_size)
        self.occupancy = np.asarray(self.occupancy, dtype=bool)
        if self.occupancy.ndim != 3:
            raise ValueError(f"occupancy must be 3-D, got shape {self.occupancy.shape}")
        if not self.voxel_size > 0:
            raise ValueError(f"voxel_size must be positive, got {self.voxel_size}")

    @property
    def shape(self) -> tuple:
        return tuple(self.occupancy.shape)

    @property
    def count(self) -> int:
        return int(np.count_nonzero(self.occupancy))

    @property
    def volume(self) -> float:
        """Occupied volume in cubic metres."""
        return self.count * self.voxel_size ** 3

    def occupied_indices(self) -> np.ndarray:
        """Integer (i, j, k) of occupied voxels, shape (N, 3)."""
        return np.argwhere(self.occupancy)

    def index_to_world(self, ijk: np.ndarray) -> np.ndarray:
        """Voxel indices (N, 3) -> world centres (N, 3)."""
        return self.origin + np.asarray(ijk, dtype=np.float64) * self.voxel_size

    def occupied_points(self) -> np.ndarray:
        """World centres of occupied voxels, shape (N, 3)."""
        return self.index_to_world(self.occupied_indices())

    def centres(self) -> np.ndarray:
        """World centres of all voxels, shape (nx, ny, nz, 3)."""
        axes = [self.origin[a] + np.arange(n) * self.voxel_size for a, n in enumerate(self.shape)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
