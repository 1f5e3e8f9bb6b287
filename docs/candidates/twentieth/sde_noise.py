import numpy as np, torch
from stable_baselines3 import A2C
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from flipperctl.policies.training import make_env_fn, zero_output_layer
from flipperctl.policies.rewards import RewardConfig
fns=[make_env_fn("Flipper-Mixed-v0",0,0,RewardConfig(preset="dense",weights={"pitch_roll":0.0},gamma=0.99),{"difficulty":[0.4,1.0]},residual_scale=0.4,residual_gate=None,belly_push=True)]
venv=VecNormalize(DummyVecEnv(fns),norm_obs=True,norm_reward=False,clip_obs=10.0)
obs=venv.reset(); O=[]
for t in range(1500):
    obs,_,_,_=venv.step(np.zeros((1,5),np.float32)); O.append(obs[0])
O=np.array(O[500:])
for L in (-2.0,-2.5,-2.7,-3.0):
    m=A2C("MlpPolicy",venv,seed=0,device="cpu",use_sde=True,sde_sample_freq=-1,policy_kwargs=dict(log_std_init=L,ortho_init=False,net_arch=[256,256]))
    zero_output_layer(m)
    with torch.no_grad():
        d=m.policy.get_distribution(torch.as_tensor(O))
        sd=d.distribution.stddev.numpy()
    print(L, "noise std per action, median over states:", np.median(sd,axis=0).round(3))
