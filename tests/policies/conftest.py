import fcntl
import importlib.util
import tempfile
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray instance (2 CPUs, loopback only) for the tests of one module. A lock file keeps a
    second instance from starting beside it when the suite runs on several pytest-xdist workers."""
    if importlib.util.find_spec("ray") is None:  # not imported here: Ray must be imported on loopback settings
        pytest.skip("Ray is not installed (pip install .[scale])")
    from flipperctl.policies.learning.ray_cluster import connect

    with open(Path(tempfile.gettempdir()) / "flipperctl-ray-tests.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            with connect("local", num_cpus=2) as ray:
                yield ray
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
