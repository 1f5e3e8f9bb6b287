"""A triangle-mesh collision shape from vertex and index lists, without pybullet's leak.

pybullet 3.2.7's ``createCollisionShape(GEOM_MESH, vertices=..., indices=...)`` keeps
two references to the vertex sequence, to every vertex in it and to the index
sequence, and never gives them back: whatever is passed stays alive for the life of
the process. The ray client's terrain is such a mesh, rebuilt on every episode
reset, so each reset kept its whole vertex and index lists (about 0.1 MB on the
mixed course; RSS grew from 194 to 230 MB over 350 resets).

pybullet copies the data into its own command buffer and holds no Python object
after the call, so every reference the call added is one it leaked: this module
counts them per object and releases exactly those. A pybullet that does not leak
adds none, and then nothing is released.
"""

from __future__ import annotations

import ctypes
import sys
from collections.abc import Sequence

import pybullet as p

_decref = ctypes.pythonapi.Py_DecRef
_decref.argtypes = [ctypes.py_object]
_decref.restype = None


def _refcounts(objects: Sequence[object]) -> list[int]:
    return [sys.getrefcount(o) for o in objects]


def create_mesh_shape(vertices: list[list[float]], indices: list[int], client: int, flags: int = p.GEOM_FORCE_CONCAVE_TRIMESH) -> int:
    """``p.createCollisionShape(p.GEOM_MESH, vertices=vertices, indices=indices, flags=flags)``
    in ``client``, leaving no reference behind; returns the shape's id."""
    if not isinstance(vertices, list) or not isinstance(indices, list):
        raise TypeError(f"vertices and indices must be lists, got {type(vertices).__name__} and {type(indices).__name__}")
    watched: list[object] = [vertices, indices, *vertices]
    before = _refcounts(watched)
    shape = p.createCollisionShape(p.GEOM_MESH, vertices=vertices, indices=indices, flags=flags, physicsClientId=client)
    after = _refcounts(watched)
    for obj, b, a in zip(watched, before, after):
        for _ in range(a - b):
            _decref(obj)
    return shape

