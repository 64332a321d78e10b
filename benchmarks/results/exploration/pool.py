import sys

import torch

torch.set_num_threads(1)
from trl_unlearn.agents import load_agent
from trl_unlearn.evaluation import evaluate
from trl_unlearn.regions import Region

for path in sys.argv[2:]:
    a = load_agent(path)
    env = a.env_id
    region = Region("x[0] > 0" if env.startswith("Cart") else "|x[4]| > 0.2")
    n = int(sys.argv[1])
    s = evaluate(a.policy, env, region, episodes=n, seed=10042)
    d = evaluate(a.policy, env, region, episodes=n, seed=10042, deterministic=True)
    print(
        f"{path.split('/')[-1]}: sampled frf {s.frf:.3f}±{s.frf_se:.3f} ret {s.return_mean:.1f}±{s.return_std:.1f} x {s.obs_mean[0]:+.3f} | det frf {d.frf:.3f}±{d.frf_se:.3f} ret {d.return_mean:.1f}",
        flush=True,
    )
