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
        self.track_speed = np.zeros(2)  # commanded belt speed, left and right (m/s)
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.match_radius = 0.03  # m, a contact that moved less than this on its link is the same contact
        # The latest per-step diagnostics (used by odometry, rewards and tests).
        self.last_contact_count = 0
        self.last_belt_slip = np.zeros(2)

    def reset(self) -> None:
        self.track_speed[:] = 0.0
        self._prev = None
        self.last_contact_count = 0
        self.last_belt_slip[:] = 0.0

    def set_track_speeds(self, left: float, right: float) -> None:
        self.track_speed[0] = left
        self.track_speed[1] = right

    def apply(self) -> int:
        """Compute and apply the belt forces for the coming physics step.

        Returns the number of belt contacts that received a force.
        """
        c = self.client
        contacts = p.getContactPoints(bodyA=self.robot_id, physicsClientId=c)
        belt = [ct for ct in contacts if ct[3] in self.link_side and ct[9] > 0.0]
        self.last_contact_count = len(belt)
        if not belt:
            self._prev = None
            self.last_belt_slip[:] = 0.0
            return 0

        links = np.fromiter((ct[3] for ct in belt), dtype=np.int64, count=len(belt))
        pos = np.array([ct[5] for ct in belt])
        n_out = -np.array([ct[7] for ct in belt])  # normalOnB points from the ground into the robot
        normal = np.fromiter((ct[9] for ct in belt), dtype=float, count=len(belt))

        _, base_orn = p.getBasePositionAndOrientation(self.robot_id, physicsClientId=c)
        y_axle = np.array(p.getMatrixFromQuaternion(base_orn))[[1, 4, 7]]  # base y axis in world

        # Velocity of the robot's material at each contact point, and the contact
        # position in its link's frame (to recognise the same contact next step).
        group_links, group = np.unique(links, return_inverse=True)
        states = p.getLinkStates(self.robot_id, group_links.tolist(), computeLinkVelocity=1, physicsClientId=c)
        g_com = np.array([st[0] for st in states])
        g_lin = np.array([st[6] for st in states])
        g_ang = np.array([st[7] for st in states])
        g_rot = np.array([p.getMatrixFromQuaternion(st[1]) for st in states]).reshape(-1, 3, 3)
        rel = pos - g_com[group]
        v_point = g_lin[group] + np.cross(g_ang[group], rel)
        local = np.einsum("nji,nj->ni", g_rot[group], rel)

        # Belt tangent: perpendicular to the axle and the contact normal.
        tangent = np.cross(y_axle, n_out)
        tnorm = np.linalg.norm(tangent, axis=1)
        on_belt = tnorm > 0.2  # a contact on the side face of a belt gets no belt drive
        tangent /= np.maximum(tnorm, 1e-9)[:, None]
        lateral = np.cross(n_out, tangent)
        side = np.fromiter((self.link_side[li] for li in links.tolist()), dtype=np.int64, count=len(belt))
        v_belt = np.where(on_belt, self.track_speed[side], 0.0)[:, None] * tangent
        slip_vec = v_point + v_belt
        slip = np.stack([(slip_vec * tangent).sum(axis=1), (slip_vec * lateral).sum(axis=1)], axis=1)

        # Bristle state of each contact: carried over from the contact of the same
        # link that was within match_radius of it in the link frame last step.
        z = np.zeros((len(belt), 2))
        prev = self._prev
        if prev is not None:
            p_links, p_local, p_z = prev
            d2 = ((local[:, None, :] - p_local[None, :, :]) ** 2).sum(axis=2)
            d2[links[:, None] != p_links[None, :]] = np.inf
            nearest = d2.argmin(axis=1)
            hit = d2[np.arange(len(belt)), nearest] < self.match_radius**2
            z[hit] = p_z[nearest[hit]]
        z += slip * self.dt

        prm = self.params
        share = normal / normal.sum()
        stiffness = self.total_mass * (2.0 * np.pi * prm.bristle_hz) ** 2 * share
        damping = prm.damping_ratio * self.total_mass / self.dt * share
        f = -(stiffness[:, None] * z + damping[:, None] * slip)
        limit = np.array([prm.mu_long * prm.traction_scale, prm.mu_lat])[None, :] * normal[:, None]
        ratio = np.sqrt(((f / limit) ** 2).sum(axis=1))
        over = ratio > 1.0
        if over.any():
            # Sliding: the force sits on the friction ellipse and the bristle
            # stretches no further than that force allows.
            f[over] /= ratio[over, None]
            z[over] = -(f[over] + damping[over, None] * slip[over]) / stiffness[over, None]
        self._prev = (links, local, z)

        force = f[:, 0:1] * tangent + f[:, 1:2] * lateral
        rid = self.robot_id
        for li, fi, pi in zip(links.tolist(), force.tolist(), pos.tolist()):
            p.applyExternalForce(rid, li, fi, pi, p.WORLD_FRAME, physicsClientId=c)
        for k in (0, 1):
            m = side == k
            self.last_belt_slip[k] = float((share[m] * slip[m, 0]).sum() / share[m].sum()) if m.any() else 0.0
        return len(belt)
