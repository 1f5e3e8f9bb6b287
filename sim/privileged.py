"""What the simulator knows and the robot does not: the critic's view in asymmetric actor-critic.

An asymmetric actor-critic (Pinto et al., 2018) trains the actor on the onboard
observation, the one it will have on the robot, and the critic on the true state as
well: the critic exists only in training, so it may see what no sensor measures, and a
better value estimate gives the actor better gradients.  Here that is the base's true
velocities and attitude, the ground's height along the track ahead (no noise, no
dropout), the flipper and belt torques, the belly's contact force and the episode's
randomised dynamics.

Every value is scaled to order one (the training's observation normalisation of a
fine-tuning run stays the student's, which covers only the onboard part).  ``mirror``
reflects a vector left to right, as ObservationBuilder.mirror does the onboard one.
"""

from __future__ import annotations

import math

import numpy as np

from ..robot.description import MIRRORED_FLIPPERS

PROFILE_X = tuple(round(-0.3 + 0.1 * i, 1) for i in range(16))  # m along the heading from the base origin
PROFILE_MISS = -1.0  # m: a ray that found no ground (past the course's end) reads as a drop

# (name, size, scale): each block is divided by its scale.
FIELDS: tuple[tuple[str, int, float], ...] = (
    ("linear_velocity", 3, 0.5),  # m/s, base frame
    ("angular_velocity", 3, 1.0),  # rad/s, base frame
    ("roll_pitch", 2, 0.5),  # rad, true
    ("profile", len(PROFILE_X), 0.3),  # m, ground height under the centreline relative to the base origin
    ("flipper_torque", 4, 1.0),  # of the flipper motor's maximum torque
    ("track_torque", 2, 1.0),  # of the weight's torque at a sprocket (m g r)
    ("belly_force", 1, 1.0),  # of the weight
    ("dynamics", 6, 1.0),  # mass, ground friction, belt traction, flipper strength, compliance (scale - 1), latency (/ 40 ms)
)
SIZE = sum(size for _, size, _ in FIELDS)


def _slices() -> dict[str, slice]:
    out, i = {}, 0
    for name, size, _ in FIELDS:
        out[name] = slice(i, i + size)
        i += size
    return out


SLICES = _slices()


def privileged_vector(env) -> np.ndarray:
    """The privileged vector of a FlipperEnv (unwrapped) now, float32 of SIZE values."""
    w, robot = env.world, env.robot
    st = w.true_state()
    rot = w.rotation()
    weight = w.total_mass * w.physics.gravity
    yaw = float(st.rpy[2])
    origin = w.base_frame_position()
    xs = np.asarray(PROFILE_X)
    xy = np.column_stack([origin[0] + math.cos(yaw) * xs, origin[1] + math.sin(yaw) * xs])
    profile = w.raycast_heights(xy, origin[2] + 3.0, origin[2] - 3.0) - origin[2]
    profile = np.where(np.isfinite(profile), profile, PROFILE_MISS)
    belly, _ = w.body_contacts()
    s = env.sample
    d = s.dynamics
    blocks = {
        "linear_velocity": rot.T @ st.linear_velocity,
        "angular_velocity": rot.T @ st.angular_velocity,
        "roll_pitch": st.rpy[:2],
        "profile": profile,
        "flipper_torque": st.flipper_torque / robot.flipper.max_torque,
        "track_torque": st.track_torque / (weight * robot.track.wheel_radius),
        "belly_force": [belly / weight],
        "dynamics": [d.mass_scale - 1.0, d.ground_friction - 1.0, d.track_traction - 1.0, d.flipper_strength - 1.0,
                     s.compliance_scale - 1.0, s.latency / 0.04],
    }
    out = np.concatenate([np.asarray(blocks[name], dtype=np.float64) / scale for name, _, scale in FIELDS])
    return np.clip(out, -10.0, 10.0).astype(np.float32)


def mirror(vec: np.ndarray) -> np.ndarray:
    """The vector of the world reflected left to right (y -> -y), for one vector or a batch (..., SIZE)."""
    v = np.array(vec, copy=True)
    sl = SLICES
    lin, ang, rp = v[..., sl["linear_velocity"]], v[..., sl["angular_velocity"]], v[..., sl["roll_pitch"]]
    lin[..., 1] *= -1.0  # sideways velocity
    ang[..., 0] *= -1.0  # roll rate
    ang[..., 2] *= -1.0  # yaw rate
    rp[..., 0] *= -1.0  # roll
    v[..., sl["flipper_torque"]] = v[..., sl["flipper_torque"]][..., list(MIRRORED_FLIPPERS)]
    v[..., sl["track_torque"]] = v[..., sl["track_torque"]][..., ::-1]
    return v
