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
        self._prev: dict[int, list[tuple[float, float, float, float, float]]] | None = None
        self.match_radius = 0.03  # m, a contact that moved less than this on its link is the same contact
        # The latest per-step diagnostics (used by odometry, rewards and tests).
        self.last_contact_count = 0
        self.last_belt_slip = np.zeros(2)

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
        self._prev = None
        self.last_contact_count = 0
        self.last_belt_slip[:] = 0.0

    def set_track_speeds(self, left: float, right: float) -> None:
        self.track_speed[0] = float(left)
        self.track_speed[1] = float(right)

    def apply(self) -> int:
        """Compute and apply the belt forces for the coming physics step.

        Returns the number of belt contacts that received a force.  This runs
        once per physics step for ~10-20 contacts: plain float arithmetic is
        several times faster than numpy at that size.
        """
        c = self.client
        rid = self.robot_id
        side_of = self.link_side
        contacts = [
            ct for ct in p.getContactPoints(bodyA=rid, physicsClientId=c) if ct[9] > 0.0 and ct[3] in side_of
        ]
        n = len(contacts)
        self.last_contact_count = n
        if n == 0:
            self._prev = None
            self.last_belt_slip[:] = 0.0
            return 0

        _, base_orn = p.getBasePositionAndOrientation(rid, physicsClientId=c)
        m = p.getMatrixFromQuaternion(base_orn)
        y0, y1, y2 = m[1], m[4], m[7]  # base y axis (the axles) in world
        x0, x1, x2 = m[0], m[3], m[6]
        z0, z1, z2 = m[2], m[5], m[8]
        states = dict(zip(self.links, p.getLinkStates(rid, self.links, computeLinkVelocity=1, physicsClientId=c)))

        total_n = 0.0
        for ct in contacts:
            total_n += ct[9]
        k_all, d_all, dt = self._stiffness / total_n, self._damping / total_n, self.dt
        mu_long, mu_lat = self._mu
        speed = self.track_speed
        prev = self._prev or {}
        match_r2 = self.match_radius * self.match_radius
        new_prev: dict[int, list[tuple[float, float, float, float, float]]] = {}
        slip_sum = [0.0, 0.0]
        n_sum = [0.0, 0.0]
        sqrt = math.sqrt
        apply_force, wf = p.applyExternalForce, p.WORLD_FRAME

        for ct in contacts:
            li = ct[3]
            px, py, pz = ct[5]
            bx, by, bz = ct[7]
            nx, ny, nz = -bx, -by, -bz  # normalOnB points from the ground into the robot
            normal = ct[9]
            st = states[li]
            cx, cy, cz = st[0]
            vx, vy, vz = st[6]
            wx, wy, wz = st[7]
            rx, ry, rz = px - cx, py - cy, pz - cz
            # Velocity of the robot's material at the contact.
            vx += wy * rz - wz * ry
            vy += wz * rx - wx * rz
            vz += wx * ry - wy * rx
            # Belt tangent t = y x n_out; lateral l = y - n_out (n_out . y).
            tx, ty, tz = y1 * nz - y2 * ny, y2 * nx - y0 * nz, y0 * ny - y1 * nx
            tn = sqrt(tx * tx + ty * ty + tz * tz)
            side = side_of[li]
            if tn > 0.2:
                tx, ty, tz = tx / tn, ty / tn, tz / tn
                belt = speed[side]
            else:  # contact on the side face of a belt: no belt drive
                belt = 0.0
            ndy = nx * y0 + ny * y1 + nz * y2
            lx, ly, lz = y0 - nx * ndy, y1 - ny * ndy, y2 - nz * ndy
            ln = sqrt(lx * lx + ly * ly + lz * lz) or 1e-9
            lx, ly, lz = lx / ln, ly / ln, lz / ln
            s_long = vx * tx + vy * ty + vz * tz + belt
            s_lat = vx * lx + vy * ly + vz * lz

            # Bristle carried over from the same contact last step (same link,
            # within match_radius in a frame moving with the robot).
            qx, qy, qz = rx * x0 + ry * x1 + rz * x2, rx * y0 + ry * y1 + rz * y2, rx * z0 + ry * z1 + rz * z2
            z_long, z_lat = s_long * dt, s_lat * dt
            best = match_r2
            for ox, oy, oz, ol, ot in prev.get(li, ()):
                d2 = (qx - ox) ** 2 + (qy - oy) ** 2 + (qz - oz) ** 2
                if d2 < best:
                    best, zl, zt = d2, ol, ot
            if best < match_r2:
                z_long += zl
                z_lat += zt
            k, d = k_all * normal, d_all * normal
            f_long = -(k * z_long + d * s_long)
            f_lat = -(k * z_lat + d * s_lat)
            ratio = sqrt((f_long / (mu_long * normal)) ** 2 + (f_lat / (mu_lat * normal)) ** 2)
            if ratio > 1.0:
                # Sliding: the force sits on the friction ellipse and the bristle
                # stretches no further than that force allows.
                f_long /= ratio
                f_lat /= ratio
                z_long = -(f_long + d * s_long) / k
                z_lat = -(f_lat + d * s_lat) / k
            new_prev.setdefault(li, []).append((qx, qy, qz, z_long, z_lat))
            apply_force(
                rid,
                li,
                (f_long * tx + f_lat * lx, f_long * ty + f_lat * ly, f_long * tz + f_lat * lz),
                (px, py, pz),
                wf,
                physicsClientId=c,
            )
            slip_sum[side] += normal * s_long
            n_sum[side] += normal
        self._prev = new_prev
        for k_side in (0, 1):
            self.last_belt_slip[k_side] = slip_sum[k_side] / n_sum[k_side] if n_sum[k_side] > 0 else 0.0
        return n
