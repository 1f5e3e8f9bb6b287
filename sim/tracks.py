"""Track traction as a moving contact surface.

Pecka et al., "Fast simulation of vehicles with non-deformable tracks"
(IROS 2017), and Gazebo's TrackedVehiclePlugin make each track contact behave
as if the contact surface moved with the belt.  pybullet exposes no contact
callback, so the same model is applied per physics step from the contact
points: the engine resolves penetration (normal forces) with zero friction on
the belt links, and this module supplies the tangential forces.

At every contact of a belt link (main track or flipper) with the world:

- the belt surface moves relative to the link with velocity
  ``v_belt = v_track * (y_axle x n_out)``: backwards on the bottom run, down
  the front of the front wheel, forwards on top; the flipper belts run with
  their side's main track, so a flipper pressed on an edge pulls the robot up;
- the slip is the velocity of the belt material over the ground;
- traction along the belt and resistance across it oppose the slip, each with
  a friction coefficient (``mu_long``, ``mu_lat``) times the contact's normal
  force, combined on a friction ellipse;
- below saturation the force is a spring-damper on the slip accumulated at
  that contact (a bristle model): a robot on a slope does not creep, and the
  ends of a turning track slide with Coulomb friction while its middle sticks,
  as in the skid-steer mechanics of real tracks.

The forces are applied at the contact points with applyExternalForce (WORLD_FRAME
forces are correct for multibody links; torques are avoided because their frame
handling has known bugs, bullet3 #1949/#3950).
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np
import pybullet as p
from numba import njit, types


@dataclass
class TractionParams:
    """Contact parameters of the belts; ranges for randomisation live in sim.config."""

    mu_long: float = 0.95  # rubber belt with grousers on wood/concrete, along the belt
    mu_lat: float = 0.5  # sliding sideways, lower than along the belt
    # Slip damping as a fraction of the critical value m/dt of the whole robot:
    # above ~1 the explicit force would overshoot within one physics step.
    damping_ratio: float = 0.5
    # Bristle stiffness as a natural frequency of the robot on it (Hz); a few Hz
    # holds a stationary robot on a slope without adding stiff dynamics.
    bristle_hz: float = 4.0
    traction_scale: float = 1.0  # randomised "track traction" multiplier


class TrackTraction:
    """Per-step tangential contact forces for the belt links of one robot."""

    def __init__(
        self,
        client: int,
        robot_id: int,
        link_side: dict[int, int],
        total_mass: float,
        dt: float,
        params: TractionParams | None = None,
    ) -> None:
        """``link_side`` maps each belt link index to its side: 0 left, 1 right."""
        self.client = client
        self.robot_id = robot_id
        self.link_side = dict(link_side)
        self.links = sorted(self.link_side)
        self.dt = dt
        self.total_mass = total_mass
        self.params = params or TractionParams()
        self.set_params(self.params)
        self.track_speed = [0.0, 0.0]  # belt speed, left and right (m/s)
        # Bristle state of last step's contacts (rows: link, point in the robot frame, stretch along, across).
        self._prev = _NO_BRISTLES
        self._row_of_link = np.full(max(self.links) + 1, -1, dtype=np.int64)
        self._row_of_link[self.links] = np.arange(len(self.links))
        self._side_of_row = np.array([self.link_side[li] for li in self.links], dtype=np.int64)
        self._speed = np.zeros(2)
        self.match_radius = 0.03  # m, a contact that moved less than this on its link is the same contact
        # The latest per-step diagnostics (used by odometry, rewards and tests).
        self.last_contact_count = 0
        self.last_belt_slip = np.zeros(2)
        # Along-belt force of the ground on the robot per side (N), positive along the
        # belt's forward drive: the drive torque is this times the sprocket radius.
        self.last_belt_force = np.zeros(2)
        # The belt contacts the next apply() reads instead of the engine's: set by restore(), as
        # a restored engine has dropped them (its contact manifolds) until it steps again.
        self._restored_contacts: list | None = None

    def set_params(self, params: TractionParams) -> None:
        """Change the contact parameters (domain randomisation does this per episode)."""
        self.params = params
        self._stiffness = self.total_mass * (2.0 * np.pi * params.bristle_hz) ** 2
        self._damping = params.damping_ratio * self.total_mass / self.dt
        self._mu = (params.mu_long * params.traction_scale, params.mu_lat * params.traction_scale)

    @property
    def friction(self) -> tuple[float, float]:
        """The belt's friction coefficients (along, across) this episode: traction_scale applied."""
        return self._mu

    def reset(self) -> None:
        self.track_speed[:] = [0.0, 0.0]
        self._prev = _NO_BRISTLES
        self._restored_contacts = None
        self.last_contact_count = 0
        self.last_belt_slip[:] = 0.0
        self.last_belt_force[:] = 0.0

    def state(self) -> tuple:
        """The bristle stretch at the last contacts, the belt contacts the next step would read
        (the engine's, as of now) and the latest outputs, for :meth:`restore`."""
        contacts = self._restored_contacts if self._restored_contacts is not None else self._belt_contacts()
        return (list(self.track_speed), self._prev.copy(), list(contacts), self.last_contact_count, self.last_belt_slip.copy(), self.last_belt_force.copy())

    def restore(self, state: tuple) -> None:
        """Go back to a :meth:`state`.  The engine it was taken from had the belt contacts of its
        last step; a restored engine has none until it steps, so the next :meth:`apply` reads the
        saved ones.  Without them the first step after a restore applies no belt force and loses
        every bristle's stretch, which lets a robot held by its belts on a slope or an edge slip."""
        speed, prev, contacts, count, slip, force = state
        self.track_speed[:] = speed
        self._prev = prev.copy()
        self._restored_contacts = list(contacts)
        self.last_contact_count = count
        self.last_belt_slip[:] = slip
        self.last_belt_force[:] = force

    def _belt_contacts(self) -> list:
        side_of = self.link_side
        return [ct for ct in p.getContactPoints(bodyA=self.robot_id, physicsClientId=self.client) if ct[9] > 0.0 and ct[3] in side_of]

    def set_track_speeds(self, left: float, right: float) -> None:
        self.track_speed[0] = float(left)
        self.track_speed[1] = float(right)

    def apply(self) -> int:
        """Compute and apply the belt forces for the coming physics step.

        Returns the number of belt contacts that received a force.  The engine
        is queried once for the contacts and once for the belt links' states;
        the per-contact arithmetic runs compiled (_belt_forces).
        """
        c = self.client
        rid = self.robot_id
        if self._restored_contacts is not None:
            contacts, self._restored_contacts = self._restored_contacts, None
        else:
            contacts = self._belt_contacts()
        n = len(contacts)
        self.last_contact_count = n
        if n == 0:
            self._prev = _NO_BRISTLES
            self.last_belt_slip[:] = 0.0
            self.last_belt_force[:] = 0.0
            return 0

        _, base_orn = p.getBasePositionAndOrientation(rid, physicsClientId=c)
        axes = np.array(p.getMatrixFromQuaternion(base_orn))
        states = p.getLinkStates(rid, self.links, computeLinkVelocity=1, physicsClientId=c)
        link_states = np.array([(*s[0], *s[6], *s[7]) for s in states])
        data = np.array([(ct[3], *ct[5], *ct[7], ct[9]) for ct in contacts])
        forces = np.empty((n, 3))
        bristles = np.empty((n, 6))
        mu_long, mu_lat = self._mu
        _belt_forces(
            data, self._row_of_link, self._side_of_row, link_states, axes, self._speed_array(), self._stiffness, self._damping,
            self.dt, mu_long, mu_lat, self._prev, self.match_radius * self.match_radius, forces, bristles, self.last_belt_slip,
            self.last_belt_force, 2.0,
        )
        self._prev = bristles
        apply_force, wf = p.applyExternalForce, p.WORLD_FRAME
        for ct, f in zip(contacts, forces.tolist()):
            apply_force(rid, ct[3], f, ct[5], wf, physicsClientId=c)
        return n

    def _speed_array(self) -> np.ndarray:
        self._speed[0], self._speed[1] = self.track_speed
        return self._speed


_NO_BRISTLES = np.empty((0, 6))

# The C library's pow, which Python's ``x ** 2`` calls: it is not always x * x to the last
# bit, and the compiled model reproduces the Python one (and every recorded episode) exactly.
# The exponent reaches the kernel as an argument so that the compiler cannot fold the call.
_c_pow = types.ExternalFunction("pow", types.float64(types.float64, types.float64))


@njit(cache=True)
def _belt_forces(data, row_of_link, side_of_row, link_states, axes, speed, stiffness, damping, dt, mu_long, mu_lat,
                 prev, match_r2, forces, bristles, belt_slip, belt_force, two):  # pragma: no cover - compiled
    """Belt forces at each contact (module docstring), into ``forces``; the bristle state
    (link, contact point in the robot frame, stretch along and across) into ``bristles``;
    the normal-weighted belt slip per side into ``belt_slip``; the sum per side of the
    forces along the belt, driven contacts only, into ``belt_force`` (what the belt's
    motor pulls against).

    ``data`` rows: link, contact point (world), normal on the ground (into the robot), normal force.
    ``link_states`` rows (indexed by ``row_of_link``): the link's centre, linear and angular velocity.
    """
    x0, y0, z0 = axes[0], axes[1], axes[2]
    x1, y1, z1 = axes[3], axes[4], axes[5]
    x2, y2, z2 = axes[6], axes[7], axes[8]
    n = data.shape[0]
    total_n = 0.0
    for i in range(n):
        total_n += data[i, 7]
    k_all, d_all = stiffness / total_n, damping / total_n
    slip_sum = np.zeros(2)
    n_sum = np.zeros(2)
    belt_force[0] = belt_force[1] = 0.0
    for i in range(n):
        li = int(data[i, 0])
        px, py, pz = data[i, 1], data[i, 2], data[i, 3]
        nx, ny, nz = -data[i, 4], -data[i, 5], -data[i, 6]  # normalOnB points from the ground into the robot
        normal = data[i, 7]
        row = row_of_link[li]
        cx, cy, cz = link_states[row, 0], link_states[row, 1], link_states[row, 2]
        vx, vy, vz = link_states[row, 3], link_states[row, 4], link_states[row, 5]
        wx, wy, wz = link_states[row, 6], link_states[row, 7], link_states[row, 8]
        rx, ry, rz = px - cx, py - cy, pz - cz
        # Velocity of the robot's material at the contact.
        vx += wy * rz - wz * ry
        vy += wz * rx - wx * rz
        vz += wx * ry - wy * rx
        # Belt tangent t = y x n_out; lateral l = y - n_out (n_out . y).
        tx, ty, tz = y1 * nz - y2 * ny, y2 * nx - y0 * nz, y0 * ny - y1 * nx
        tn = math.sqrt(tx * tx + ty * ty + tz * tz)
        side = side_of_row[row]
        if tn > 0.2:
            tx, ty, tz = tx / tn, ty / tn, tz / tn
            belt = speed[side]
        else:  # contact on the side face of a belt: no belt drive
            belt = 0.0
        ndy = nx * y0 + ny * y1 + nz * y2
        lx, ly, lz = y0 - nx * ndy, y1 - ny * ndy, y2 - nz * ndy
        ln = math.sqrt(lx * lx + ly * ly + lz * lz)
        if ln == 0.0:
            ln = 1e-9
        lx, ly, lz = lx / ln, ly / ln, lz / ln
        s_long = vx * tx + vy * ty + vz * tz + belt
        s_lat = vx * lx + vy * ly + vz * lz

        # Bristle carried over from the same contact last step (same link,
        # within match_radius in a frame moving with the robot).
        qx, qy, qz = rx * x0 + ry * x1 + rz * x2, rx * y0 + ry * y1 + rz * y2, rx * z0 + ry * z1 + rz * z2
        z_long, z_lat = s_long * dt, s_lat * dt
        best = match_r2
        zl = zt = 0.0
        for j in range(prev.shape[0]):
            if prev[j, 0] != li:
                continue
            d2 = _c_pow(qx - prev[j, 1], two) + _c_pow(qy - prev[j, 2], two) + _c_pow(qz - prev[j, 3], two)
            if d2 < best:
                best, zl, zt = d2, prev[j, 4], prev[j, 5]
        if best < match_r2:
            z_long += zl
            z_lat += zt
        k, d = k_all * normal, d_all * normal
        f_long = -(k * z_long + d * s_long)
        f_lat = -(k * z_lat + d * s_lat)
        ratio = math.sqrt(_c_pow(f_long / (mu_long * normal), two) + _c_pow(f_lat / (mu_lat * normal), two))
        if ratio > 1.0:
            # Sliding: the force sits on the friction ellipse and the bristle
            # stretches no further than that force allows.
            f_long /= ratio
            f_lat /= ratio
            z_long = -(f_long + d * s_long) / k
            z_lat = -(f_lat + d * s_lat) / k
        bristles[i, 0], bristles[i, 1], bristles[i, 2], bristles[i, 3] = li, qx, qy, qz
        bristles[i, 4], bristles[i, 5] = z_long, z_lat
        forces[i, 0] = f_long * tx + f_lat * lx
        forces[i, 1] = f_long * ty + f_lat * ly
        forces[i, 2] = f_long * tz + f_lat * lz
        slip_sum[side] += normal * s_long
        n_sum[side] += normal
        if tn > 0.2:
            belt_force[side] -= f_long  # t runs backwards under the robot: the belt's own motion there
    for k_side in range(2):
        belt_slip[k_side] = slip_sum[k_side] / n_sum[k_side] if n_sum[k_side] > 0 else 0.0
