"""Episode resets keep no memory: the ray client's terrain mesh and the per-offset URDFs.

Two things grew the process by about 0.1 MB per reset: pybullet's
``createCollisionShape(GEOM_MESH, vertices=..., indices=...)`` keeps references to the
lists it is given (sim.bullet_mesh releases them), and pybullet keeps every URDF a client
loaded, by path, until that client disconnects (one file per centre-of-mass offset).
"""

from __future__ import annotations

import gc
import os
import sys
import tracemalloc
from contextlib import closing

import pybullet as p
import pytest

from flipperctl.sim.bullet_mesh import create_mesh_shape
from flipperctl.sim.env import FlipperEnv

# sim/world.py builds the ray terrain through sim.bullet_mesh.create_mesh_shape and renews its
# physics client after a bounded number of centre-of-mass URDFs: resets keep no memory.


def _box_mesh(n: int) -> tuple[list[list[float]], list[int]]:
    vertices = [[0.1 * k + 0.05 * sx, 0.5 * sy, 0.2 * (sz + 1)] for k in range(n) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    indices = [8 * k + i for k in range(n) for a, b, c, d in faces for i in (a, b, c, a, c, d)]
    return vertices, indices


def test_a_mesh_shape_keeps_no_reference_to_its_lists_and_still_stops_rays():
    client = p.connect(p.DIRECT)
    try:
        vertices, indices = _box_mesh(40)
        watched = [vertices, indices, *vertices]
        before = [sys.getrefcount(o) for o in watched]
        shape = create_mesh_shape(vertices, indices, client)
        assert [sys.getrefcount(o) for o in watched] == before
        body = p.createMultiBody(0, shape, -1, [0, 0, 0], physicsClientId=client)
        hit = p.rayTestBatch([[1.0, 0.0, 2.0]], [[1.0, 0.0, -1.0]], physicsClientId=client)[0]
        assert hit[0] == body and hit[3][2] == pytest.approx(0.4, abs=1e-6)
        with pytest.raises(TypeError, match="must be lists"):
            create_mesh_shape(tuple(vertices), indices, client)  # type: ignore[arg-type]
    finally:
        p.disconnect(physicsClientId=client)


def test_mesh_shapes_built_again_and_again_keep_no_python_memory():
    client = p.connect(p.DIRECT)
    try:
        for _ in range(5):
            create_mesh_shape(*_box_mesh(60), client)
        gc.collect()
        tracemalloc.start()
        start = tracemalloc.get_traced_memory()[0]
        for _ in range(100):
            p.resetSimulation(physicsClientId=client)
            create_mesh_shape(*_box_mesh(60), client)
        gc.collect()
        grown = tracemalloc.get_traced_memory()[0] - start
        tracemalloc.stop()
        # The plain call keeps each mesh's lists: about 100 kB per mesh of 60 boxes, 10 MB here.
        assert grown < 200_000, grown
    finally:
        p.disconnect(physicsClientId=client)


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def test_env_resets_keep_no_python_memory():
    with closing(FlipperEnv(terrain="mixed")) as env:
        for seed in range(10):
            env.reset(seed=seed)
        gc.collect()
        tracemalloc.start()
        start = tracemalloc.get_traced_memory()[0]
        for seed in range(10, 60):
            env.reset(seed=seed)
        gc.collect()
        grown = tracemalloc.get_traced_memory()[0] - start
        tracemalloc.stop()
    # A kept ray mesh is about 80 kB per reset on the mixed course: 4 MB in 50 resets.
    assert grown < 300_000, grown


@pytest.mark.slow
def test_a_thousand_resets_grow_rss_by_less_than_5_mb():
    with closing(FlipperEnv(terrain="mixed")) as env:
        for seed in range(50):  # warm-up: allocator pools, caches of the first episodes
            env.reset(seed=seed)
        gc.collect()
        start = _rss_mb()
        for seed in range(50, 1050):
            env.reset(seed=seed)
        gc.collect()
        grown = _rss_mb() - start
    assert grown < 5.0, f"RSS grew {grown:.1f} MB over 1000 resets"
