"""Shared test fixtures.

Tests never send discovery traffic off the machine: the environment is pinned to localhost
discovery and a random ROS domain before anything imports rclpy.
"""

import os
import random
from pathlib import Path

import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 100)))

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def shared_dir():
    """../shared, or skip the test when it is absent."""
    if not SHARED.is_dir():
        pytest.skip("../shared is absent")
    return SHARED


@pytest.fixture(scope="session")
def utrecht_dir(shared_dir):
    d = shared_dir / "multiview" / "utrecht_4cam"
    if not (d / "cam1" / "video.avi").is_file():
        pytest.skip("../shared/multiview/utrecht_4cam is absent")
    return d
