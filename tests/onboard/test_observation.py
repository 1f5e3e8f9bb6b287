"""The one observation builder: layout, inpainting of missing heightmap cells, reuse of the last map."""

import numpy as np

from flipperctl.onboard import HeightmapSpec, ObservationBuilder, fill_missing
from flipperctl.onboard.state import EstimatedState


def _state() -> EstimatedState:
    return EstimatedState(
        roll=0.01,
        pitch=-0.02,
        angular_velocity=np.zeros(3),
        flipper_position=np.zeros(4),
        flipper_velocity=np.zeros(4),
        flipper_torque=np.zeros(4),
    )


def _ramp(spec: HeightmapSpec) -> np.ndarray:
    nx, ny = spec.shape
    return np.tile(np.linspace(-0.2, 0.4, nx)[:, None], (1, ny))


def test_missing_cells_are_inpainted_from_their_neighbours():
    spec = HeightmapSpec()
    hm = _ramp(spec)
    holed = hm.copy()
    holed[8:11, 4:6] = np.nan
    filled = fill_missing(holed)
    assert np.all(np.isfinite(filled))
    # A hole in a smooth ramp is filled with values between the rows around it.
    assert np.all(filled[8:11, 4:6] >= hm[7, 0] - 1e-3) and np.all(filled[8:11, 4:6] <= hm[11, 0] + 1e-3)
    assert np.allclose(filled[~np.isnan(holed)], hm[~np.isnan(holed)], atol=1e-6)
    assert np.all(fill_missing(np.full(spec.shape, np.nan)) == 0.0)


def test_a_changed_heightmap_is_never_served_from_the_last_build():
    spec = HeightmapSpec()
    b = ObservationBuilder(heightmap=spec)
    cells = b.slices["heightmap"]
    hm = _ramp(spec)
    hm[3, 3] = np.nan
    first = b.build(_state(), 0.3, np.zeros(5), hm)
    again = b.build(_state(), 0.3, np.zeros(5), hm.copy())
    assert np.array_equal(first, again)
    # The caller changes its array in place (as a driver refilling a buffer would):
    # the builder must see the new values, not its kept result.
    hm[:, :] += 0.1
    shifted = b.build(_state(), 0.3, np.zeros(5), hm)
    assert np.allclose(shifted[cells], np.clip(first[cells] + 0.1, -spec.clip, spec.clip), atol=1e-5)
    # A new missing cell with the values otherwise unchanged is a different map too.
    hm[5, 5] = np.nan
    holed = b.build(_state(), 0.3, np.zeros(5), hm)
    fresh = ObservationBuilder(heightmap=spec).build(_state(), 0.3, np.zeros(5), hm)
    assert np.array_equal(holed, fresh)


def test_non_finite_state_values_reach_the_policy_as_zeros():
    b = ObservationBuilder(heightmap=None)
    st = _state()
    st.roll = float("nan")
    st.flipper_torque = np.array([np.inf, -np.inf, 1.0, 0.0])
    obs = b.build(st, 0.3, np.zeros(5))
    assert np.all(np.isfinite(obs))
    assert obs[b.slices["roll_pitch"]][0] == 0.0
    assert np.array_equal(obs[b.slices["flipper_torque"]][:2], [0.0, 0.0])
    assert obs[b.slices["flipper_torque"]][2] > 0.0


def test_mirroring_twice_is_the_identity_and_swaps_left_and_right():
    from flipperctl.onboard import ActionMapping

    b = ObservationBuilder(heightmap=HeightmapSpec())
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(3, b.size)).astype(np.float32)
    m = b.mirror(obs)
    np.testing.assert_array_equal(b.mirror(m), obs)
    s = b.slices
    np.testing.assert_array_equal(m[:, s["roll_pitch"]], obs[:, s["roll_pitch"]] * [-1, 1])
    np.testing.assert_array_equal(m[:, s["angular_velocity"]], obs[:, s["angular_velocity"]] * [-1, 1, -1])
    k = s["flipper_position"].start
    np.testing.assert_array_equal(m[:, k : k + 4], obs[:, [k + 1, k, k + 3, k + 2]])
    nx, ny = b.heightmap.shape
    hm = obs[:, s["heightmap"]].reshape(3, nx, ny)
    np.testing.assert_array_equal(m[:, s["heightmap"]].reshape(3, nx, ny)[:, :, 0], hm[:, :, ny - 1])
    np.testing.assert_array_equal(m[:, s["forward_speed"]], obs[:, s["forward_speed"]])
    mapping = ActionMapping()
    a = np.array([0.1, -0.2, 0.3, -0.4, 0.5], np.float32)
    np.testing.assert_array_equal(mapping.mirror(a), np.array([-0.2, 0.1, -0.4, 0.3, 0.5], np.float32))
    np.testing.assert_array_equal(mapping.mirror(mapping.mirror(a)), a)


def test_the_baseline_acts_mirrored_on_a_mirrored_observation():
    """The baseline is left-right symmetric; this pins the mirror maps to its conventions."""
    from flipperctl.onboard import ActionMapping
    from flipperctl.policies.runtime.baseline import BaselineController

    b, mapping = ObservationBuilder(heightmap=HeightmapSpec()), ActionMapping()
    base = BaselineController(b, mapping)
    rng = np.random.default_rng(1)
    nx, ny = b.heightmap.shape
    for _ in range(20):
        obs = np.zeros(b.size, np.float32)
        obs[:2] = rng.uniform(-0.4, 0.4, 2)
        step = np.where(np.arange(nx)[:, None] > rng.integers(10, 18), rng.uniform(-0.3, 0.3), 0.0)
        obs[b.slices["heightmap"]] = (step + rng.uniform(-0.05, 0.05, (nx, ny)) * (np.arange(ny) < 3)).ravel()
        np.testing.assert_allclose(base(b.mirror(obs)), mapping.mirror(base(obs)), atol=1e-6)
