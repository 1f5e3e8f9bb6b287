"""The compiled belt-force kernel computes exactly what its Python source says."""

import math

import numpy as np

from flipperctl.sim import tracks


def _case(rng: np.random.Generator, n: int, links=(1, 2, 4, 5, 7, 8)):
    link = rng.choice(links, n).astype(float)
    points = rng.normal(0.0, 0.3, (n, 3))
    normals = rng.normal(0.0, 1.0, (n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    force = rng.uniform(0.5, 200.0, n)
    data = np.column_stack([link, points, normals, force])
    row_of_link = np.full(max(links) + 1, -1, dtype=np.int64)
    row_of_link[list(links)] = np.arange(len(links))
    side_of_row = np.array([0, 1, 0, 1, 0, 1], dtype=np.int64)
    link_states = rng.normal(0.0, 0.5, (len(links), 9))
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    x, y, z, w = q
    axes = np.array([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                     2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                     2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)])
    # Last step's bristles: some near this step's points (same contact), some not.
    prev = np.column_stack([link, points + rng.normal(0.0, 0.02, (n, 3)), rng.normal(0.0, 1e-3, (n, 2))])
    return data, row_of_link, side_of_row, link_states, axes, prev


def _run(fn, case, speed, mu):
    data, row_of_link, side_of_row, link_states, axes, prev = case
    n = len(data)
    forces, bristles, slip, belt = np.empty((n, 3)), np.empty((n, 6)), np.zeros(2), np.zeros(2)
    fn(data, row_of_link, side_of_row, link_states, axes, speed, 2.0e4, 3.0e3, 0.01, mu[0], mu[1], prev, 0.03**2,
       forces, bristles, slip, belt, 2.0)
    return forces, bristles, slip, belt


def test_compiled_kernel_matches_its_python_source_bit_for_bit(monkeypatch):
    rng = np.random.default_rng(7)
    cases = [(_case(rng, n), rng.uniform(-1.0, 1.0, 2), mu) for n in (1, 6, 20) for mu in ((0.95, 0.5), (0.1, 0.05))]
    compiled = [_run(tracks._belt_forces, *c) for c in cases]
    # Interpreted, the kernel calls math.pow where the compiled code calls the C library's pow.
    monkeypatch.setattr(tracks, "_c_pow", math.pow)
    for (case, speed, mu), got in zip(cases, compiled):
        want = _run(tracks._belt_forces.py_func, case, speed, mu)
        for a, b in zip(got, want):
            assert np.array_equal(a, b)
    # No belt force exceeds the friction ellipse's long axis (mu_long x normal force), and the
    # cases include both regimes: on the ellipse (sliding) and well inside it (sticking).
    for (case, _, mu), (f, _, _, _) in zip(cases, compiled):
        r = np.linalg.norm(f, axis=1) / (case[0][:, 7] * mu[0])
        assert (r <= 1.0 + 1e-9).all()
    all_r = np.concatenate([np.linalg.norm(f, axis=1) / (c[0][:, 7] * mu[0]) for (c, _, mu), (f, _, _, _) in zip(cases, compiled)])
    assert (all_r < 0.3).any() and (all_r > 0.9).any()


def test_the_belt_force_is_the_sum_per_side_of_the_driven_contacts_forces_along_the_belt():
    rng = np.random.default_rng(3)
    case = _case(rng, 12)
    forces, _, _, belt = _run(tracks._belt_forces, case, np.array([0.3, -0.2]), (0.9, 0.5))
    data, row_of_link, side_of_row, _, axes, _ = case
    y = axes.reshape(3, 3)[:, 1]  # the robot's y axis (the axles) in the world
    want = np.zeros(2)
    for (link, *_, nx, ny, nz, _), f in zip(data, forces):
        n_out = -np.array([nx, ny, nz])
        t = np.cross(y, n_out)
        if np.linalg.norm(t) > 0.2:  # a contact on the belt's face, not its side
            want[side_of_row[row_of_link[int(link)]]] -= f @ (t / np.linalg.norm(t))
    np.testing.assert_allclose(belt, want, atol=1e-9)
