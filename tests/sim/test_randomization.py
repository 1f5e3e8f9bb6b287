"""Randomisation draws are pinned: the same seed gives the same episode values.

The recorded values below are what sample_episode and FlipperEnv.reset drew for
these seeds; the shipped policies' evaluation figures depend on them, so a change
to how the terms are written must not change a single draw.
"""

from contextlib import closing

import numpy as np
import pytest

from flipperctl.sim.config import DEFAULT_RANDOMIZATION, RandomizationConfig, SensorConfig
from flipperctl.sim.env import FlipperEnv
from flipperctl.sim.randomization import TERMS, sample_episode

SHIFTED = dict(DEFAULT_RANDOMIZATION, mass=(1.2, 1.2), heightmap_dropout=(50.0, 60.0), imu_bias=(2.0, 2.0))
CONFIGS = {
    "default": RandomizationConfig(),
    "shifted": RandomizationConfig(terms=SHIFTED),
    "disabled": RandomizationConfig(enabled=False),
}

RECORDED_SAMPLES = {'default/0': {'compliance_scale': 1.0458993121967997,
               'control_jitter': 0.09350724237877683,
               'dynamics': {'com_offset': [-0.014, -0.028],
                            'flipper_strength': 1.042654310306872,
                            'ground_friction': 1.103317559800068,
                            'inertia_scale': 0.7099165813171174,
                            'mass_scale': 1.027392337464291,
                            'track_traction': 1.0412755577277721},
               'latency': 0.026308749743962682,
               'noise': {'accel_bias': [-0.0001776434276332941,
                                        0.00019891310812987324,
                                        2.270831174133706e-05],
                         'accel_noise': 0.13158535541215322,
                         'encoder_noise': 0.0015994237810747695,
                         'gyro_bias': [1.957503344493431e-05, -2.5545519627710235e-05, 1.257822958247677e-05],
                         'gyro_noise': 0.013158535541215322,
                         'heightmap_dropout': 0.0016991802687277779,
                         'heightmap_noise': 0.011340308317964879,
                         'orientation_noise': 0.006579267770607661,
                         'torque_noise': 0.7997118905373848,
                         'track_speed_noise': 0.003998559452686924},
               'terrain_scale': 0.9248566552999128,
               'values': {'com': -0.013812797174167779,
                          'compliance': 1.0458993121967997,
                          'control_jitter': 0.09350724237877683,
                          'encoder_noise': 0.7997118905373848,
                          'flipper_strength': 1.042654310306872,
                          'ground_friction': 1.103317559800068,
                          'heightmap_dropout': 0.0849590134363889,
                          'heightmap_noise': 1.1340308317964878,
                          'imu_bias': 0.002738500170148095,
                          'imu_noise': 1.3158535541215322,
                          'inertia': 0.7099165813171174,
                          'latency': 0.026308749743962682,
                          'mass': 1.027392337464291,
                          'terrain': 0.9248566552999128,
                          'track_traction': 1.0412755577277721}},
 'default/123': {'compliance_scale': 0.9553148795594213,
                 'control_jitter': 0.0889892693111186,
                 'dynamics': {'com_offset': [-0.027, -0.017],
                              'flipper_strength': 1.1693379992108226,
                              'ground_friction': 0.9439764752712576,
                              'inertia_scale': 0.8106230864192018,
                              'mass_scale': 1.0364703726496287,
                              'track_traction': 1.0312094506655773},
                 'latency': 0.03459263684779006,
                 'noise': {'accel_bias': [0.006366150076021791, 0.020939929715705102, -0.013134600725567928],
                           'accel_noise': 0.10129704552295321,
                           'encoder_noise': 0.0025982502572401657,
                           'gyro_bias': [0.001588554264758244, -0.0014023588297586845, 0.001183017602438678],
                           'gyro_noise': 0.01012970455229532,
                           'heightmap_dropout': 0.013893337489024049,
                           'heightmap_noise': 0.012772475552790713,
                           'orientation_noise': 0.00506485227614766,
                           'torque_noise': 1.299125128620083,
                           'track_speed_noise': 0.006495625643100415},
                 'terrain_scale': 0.933180798648149,
                 'values': {'com': -0.026770738871866637,
                            'compliance': 0.9553148795594213,
                            'control_jitter': 0.0889892693111186,
                            'encoder_noise': 1.299125128620083,
                            'flipper_strength': 1.1693379992108226,
                            'ground_friction': 0.9439764752712576,
                            'heightmap_dropout': 0.6946668744512025,
                            'heightmap_noise': 1.2772475552790712,
                            'imu_bias': 0.24496460106879647,
                            'imu_noise': 1.012970455229532,
                            'inertia': 0.8106230864192018,
                            'latency': 0.03459263684779006,
                            'mass': 1.0364703726496287,
                            'terrain': 0.933180798648149,
                            'track_traction': 1.0312094506655773}},
 'disabled/1': {'compliance_scale': 1.0,
                'control_jitter': 0.0,
                'dynamics': {'com_offset': [0.0, 0.0],
                             'flipper_strength': 1.0,
                             'ground_friction': 1.0,
                             'inertia_scale': 1.0,
                             'mass_scale': 1.0,
                             'track_traction': 1.0},
                'latency': 0.0,
                'noise': {'accel_bias': [0.0, 0.0, 0.0],
                          'accel_noise': 0.1,
                          'encoder_noise': 0.002,
                          'gyro_bias': [0.0, 0.0, 0.0],
                          'gyro_noise': 0.01,
                          'heightmap_dropout': 0.02,
                          'heightmap_noise': 0.01,
                          'orientation_noise': 0.005,
                          'torque_noise': 1.0,
                          'track_speed_noise': 0.005},
                'terrain_scale': 1.0,
                'values': {}},
 'shifted/7': {'compliance_scale': 1.0642456836765533,
               'control_jitter': 0.04679349528437208,
               'dynamics': {'com_offset': [0.024, 0.017],
                            'flipper_strength': 0.80210612182623,
                            'ground_friction': 0.9750415712278063,
                            'inertia_scale': 0.8351243139943552,
                            'mass_scale': 1.2,
                            'track_traction': 1.0373553445396262},
               'latency': 0.03391208286256139,
               'noise': {'accel_bias': [0.021398940829796986, 0.1982001133737571, 0.11706476768550123],
                         'accel_noise': 0.08030324268193136,
                         'encoder_noise': 0.002244358458882325,
                         'gyro_bias': [-0.009805216493835017, -0.0021969477646941373, 0.000181930358318132],
                         'gyro_noise': 0.008030324268193136,
                         'heightmap_dropout': 1.0,
                         'heightmap_noise': 0.019834402215228274,
                         'orientation_noise': 0.004015162134096568,
                         'torque_noise': 1.1221792294411626,
                         'track_speed_noise': 0.005610896147205813},
               'terrain_scale': 0.9320424067715689,
               'values': {'com': 0.023832828058174528,
                          'compliance': 1.0642456836765533,
                          'control_jitter': 0.04679349528437208,
                          'encoder_noise': 1.1221792294411626,
                          'flipper_strength': 0.80210612182623,
                          'ground_friction': 0.9750415712278063,
                          'heightmap_dropout': 52.15308698235599,
                          'heightmap_noise': 1.9834402215228273,
                          'imu_bias': 2.0,
                          'imu_noise': 0.8030324268193135,
                          'inertia': 0.8351243139943552,
                          'latency': 0.03391208286256139,
                          'mass': 1.2,
                          'terrain': 0.9320424067715689,
                          'track_traction': 1.0373553445396262}}}

RECORDED_RESETS = {3: {'com': -0.015791369604234017,
     'compliance': 0.9319477829274158,
     'control_jitter': 0.011367201992140342,
     'encoder_noise': 1.1962159966701553,
     'flipper_strength': 0.9916205192563337,
     'ground_friction': 0.9235321605600998,
     'heightmap_dropout': 0.004470250526508512,
     'heightmap_noise': 0.9390811235187306,
     'imu_bias': 0.5167401826213637,
     'imu_noise': 0.891228190495662,
     'inertia': 1.0492972216386207,
     'latency': 0.032037314542276436,
     'mass': 0.9171298334287249,
     'terrain': 1.0946920549532826,
     'track_traction': 0.9933126940236474},
 42: {'com': -0.00366729361487686,
      'compliance': 1.0572128610553908,
      'control_jitter': 0.04503859378955671,
      'encoder_noise': 1.3276311719925822,
      'flipper_strength': 1.104455880796141,
      'ground_friction': 0.9235443369719124,
      'heightmap_dropout': 2.2742632202561213,
      'heightmap_noise': 1.4474965986830972,
      'imu_bias': 0.9267649888486018,
      'imu_noise': 0.8707980242325812,
      'inertia': 1.1184208174356183,
      'latency': 0.013843408980266377,
      'mass': 1.0547912097111927,
      'terrain': 0.9709051936259737,
      'track_traction': 1.0475622351636757}}


def _as_dict(s) -> dict:
    noise = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in vars(s.noise).items()}
    dyn = dict(vars(s.dynamics), com_offset=list(s.dynamics.com_offset))
    return {
        "dynamics": dyn,
        "noise": noise,
        "compliance_scale": s.compliance_scale,
        "latency": s.latency,
        "control_jitter": s.control_jitter,
        "terrain_scale": s.terrain_scale,
        "values": s.values,
    }


@pytest.mark.parametrize("key", sorted(RECORDED_SAMPLES))
def test_sample_episode_gives_the_recorded_values(key):
    config, seed = key.split("/")
    s = sample_episode(CONFIGS[config], SensorConfig(), np.random.default_rng(int(seed)))
    assert _as_dict(s) == RECORDED_SAMPLES[key]


def test_env_reset_gives_the_recorded_randomisation():
    with closing(FlipperEnv()) as env:
        for seed, values in RECORDED_RESETS.items():
            _, info = env.reset(seed=seed)
            assert info["randomization"] == values, seed
        # The episode's parameters are the first draws of the seed's stream.
        _, info = env.reset(seed=0)
        assert info["randomization"] == RECORDED_SAMPLES["default/0"]["values"]


def test_a_single_point_range_fixes_the_value_and_keeps_the_other_draws():
    nominal = sample_episode(CONFIGS["default"], SensorConfig(), np.random.default_rng(7))
    shifted = sample_episode(CONFIGS["shifted"], SensorConfig(), np.random.default_rng(7))
    assert shifted.dynamics.mass_scale == 1.2 and nominal.dynamics.mass_scale != 1.2
    assert shifted.noise.heightmap_dropout == 1.0  # a probability: capped
    for name in set(DEFAULT_RANDOMIZATION) - {"mass", "heightmap_dropout", "imu_bias"}:
        assert shifted.values[name] == nominal.values[name], name


def test_every_configured_term_has_one_declared_term():
    assert list(TERMS) == list(DEFAULT_RANDOMIZATION)
