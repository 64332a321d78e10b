#!/usr/bin/env bash
# The method comparison of issue 9 over the CartPole pool (benchmarks/results/pool/):
# the paper's exact setting, ours, avoid (stored data only; also with its reward term), and PPO fine-tuning on the
# region-shaped reward with the hybrid budget (4,096 env steps, under 5K) and the
# paper's baseline budget (50K), on 8 agents x 3 batch seeds.
#
#   bash benchmarks/compare_pool.sh            # about 2 hours on 2 cores
#
# Writes the rows of benchmarks/results/pool_comparison/ (runs.jsonl.gz; the run folders stay in runs/
# there, not committed) and report.md there.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=benchmarks/results/pool_comparison
POOL=benchmarks/results/pool/agents
SHIPPED=trl_unlearn/pretrained
# Moderate occupancy (start FRF 0.2-0.8): 44, 52, 53 (final agents), 50 at 450K frames.
# High occupancy (>= 0.9): 43, 45, 49, 50 (final agents).
AGENTS=$SHIPPED/CartPole-v1-seed44-047e372d25a7.pt,$POOL/CartPole-v1-seed52-501k.pt,$POOL/CartPole-v1-seed53-501k.pt,$POOL/CartPole-v1-seed50-450k.pt,$SHIPPED/CartPole-v1-seed43-17b4cf4d42b8.pt,$POOL/CartPole-v1-seed45-c821566aa222.pt,$POOL/CartPole-v1-seed49-501k.pt,$POOL/CartPole-v1-seed50-501k.pt
COMMON=(seed=42,43,44 "agent.path=$AGENTS" eval.every=500 progress=false hydra/launcher=joblib hydra.launcher.n_jobs=2)
# The committed stored/ (paper, ours, and avoid with one critic) was made at commit
# 99ef3a3 by `method=paper,paper_tuned,avoid`, before avoid averaged several critics or
# iterated; the first avoid is what `method.critics=1 method.rounds=1
# method.support_quantile=0` computes now. avoid_reward/ (commit 9b80704) tried a reward
# term, `method.reward_weight=1`, since removed (README, "Beyond the paper").
# avoid_ensemble/ and avoid_rounds/ were made at 61724e5, when one round without support
# pessimism was still the default (hence the explicit overrides below).
python -m trl_unlearn -m method=paper,paper_tuned "${COMMON[@]}" hydra.sweep.dir=$OUT/runs/stored
python -m trl_unlearn -m method=avoid method.critics=1 method.rounds=1 method.support_quantile=0 "${COMMON[@]}" hydra.sweep.dir=$OUT/runs/avoid_single
python -m trl_unlearn -m method=avoid method.critics=3 method.kl_budget=0.1 method.rounds=1 method.support_quantile=0 "${COMMON[@]}" hydra.sweep.dir=$OUT/runs/avoid_ensemble
python -m trl_unlearn -m method=avoid method.rounds=2 method.support_quantile=0.01 "${COMMON[@]}" hydra.sweep.dir=$OUT/runs/avoid_rounds
# avoid_hidden64_{moderate,high}/ were made at 0c32f9a from a clean clone, one sweep per
# occupancy class (the first four agents, then the last four); 64-unit critics are the
# default since. Today's default avoid is the line below.
python -m trl_unlearn -m method=avoid method.critic_hidden=64 "${COMMON[@]}" hydra.sweep.dir=$OUT/runs/avoid_hidden64
python -m trl_unlearn -m method=finetune method.env_steps=4096,50000 method.eval_every_frames=50000 "${COMMON[@]}" hydra.sweep.dir=$OUT/runs/env
# A sweep rerun replaces that sweep's rows in runs.jsonl.gz; the others stay. The report and its
# figures are drawn from the rows.
python benchmarks/compact_results.py $OUT
python benchmarks/regenerate.py --report pool_comparison
