"""Probe (fourteenth session, not package code): the baseline with its flippers forced to one
posture wherever the terrain under the belly is uneven, on the nominal_mixed_200 courses the
baseline fails on rough ground.

    python docs/candidates/fourteenth/lift_probe.py relief FRONT,REAR RELIEF SEED...
    python docs/candidates/fourteenth/lift_probe.py relief 20,-30 0.06 20014 20018 20021 20057 20087 20114 20116 20123 20132 20144

`relief`: the posture (front and rear flipper angles, deg; positive lifts the tip) at full torque
whenever the heightmap cells under the belly (|x| <= 0.35 m, |y| <= 0.12 m) differ by more than
RELIEF m and the pitch is under 12 deg. `stall`: the same, only while the odometry speed is below
0.3 of the commanded speed. Odometry reads the belts, so a stalled robot whose belts spin reads full
speed: in practice `stall` fires only in the first steps from rest, a nudge (on seed 20114, steps
0-2 only). Run with the nudge, the baseline crossed 2 of these 10 courses, with either posture: these
stalls are chaotic, and that is the level a posture must beat.
"""

import math
import sys

import numpy as np

import flipperctl.sim  # noqa: F401
from flipperctl.policies.baseline import BaselineController
from flipperctl.policies.evaluation import make_eval_env, run_episode


class ForcedPosture(BaselineController):
    def __init__(self, *a, mode: str = "relief", angles: tuple[float, float] = (-30.0, -30.0), relief: float = 0.05, **k):
        super().__init__(*a, **k)
        _, gy = self.heightmap_spec.cell_centres()
        self._belly_cols = np.flatnonzero(np.abs(gy[0]) <= 0.12)
        self.mode, self.angles, self.relief = mode, angles, relief

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        a = super().__call__(obs)
        s = self.builder.slices
        under = obs[s["heightmap"]].reshape(self._shape)[self._under][:, self._belly_cols]
        hit = float(np.nanmax(under) - np.nanmin(under)) > self.relief
        if self.mode == "stall":
            hit = hit and float(obs[s["forward_speed"]][0]) < 0.3 * float(obs[s["commanded_speed"]][0])
        if hit and abs(float(obs[s["roll_pitch"]][1])) < math.radians(12.0):
            front, rear = self.angles
            a = self.mapping.to_action(np.radians([front, front, rear, rear]), self.mapping.robot.flipper.max_torque)
        return a


def main() -> None:
    mode, angles, relief, seeds = sys.argv[1], tuple(float(v) for v in sys.argv[2].split(",")), float(sys.argv[3]), [int(v) for v in sys.argv[4:]]
    env = make_eval_env("mixed", (0.0, 1.0))
    u = env.unwrapped
    ctl = ForcedPosture(u.builder, u.mapping, u.config.physics.control_hz, mode=mode, angles=angles, relief=relief)
    crossed = 0
    for seed in seeds:
        r = run_episode(env, ctl, seed)
        crossed += r["success"]
        print(seed, r["success"], "tipped" if r["tipped"] else "stuck" if r["stuck"] else "", round(r["progress_fraction"], 2), flush=True)
    print("crossed", crossed, "of", len(seeds), sys.argv[1:4])


if __name__ == "__main__":
    main()
