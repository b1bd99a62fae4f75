"""Training throughput of the shipped full-range recipe against the previous one, measured side by
side in one run: env-steps per second of PPO training and the share of it spent collecting rollouts
(policy inference + the batched physics) versus updating (PPO's epochs of minibatch gradient steps),
for 1 and 2 torch threads. The shipped recipe runs as train.py runs it, with Adam's multi-tensor
step (``cpa_gym_agents.training.train.foreach_optimizers``: the same weights bit for bit);
"no-foreach" is the same recipe with the single-tensor step, as the previous recipe ran.

    python benchmarks/bench_train.py [--rounds 3] [--rollouts 2] [--threads 1 2]

Each configuration trains a fresh model on the task's training variant
(``cpa_gym_agents.tasks.TRAINING_ENV_KWARGS``) for ``--rollouts`` rollouts per round, after one
untimed warm-up rollout (torch's first passes, numba's cache load); rounds alternate
between configurations so that load from elsewhere lands on all of them, and each keeps its
best round. The ratio against the previous recipe is what to compare across machines; the
absolute rates depend on the CPU (printed). Pinned for reference, the previous recipe as
measured when the recipe question was raised (a 2-core AMD EPYC, idle): 3,690 env-steps/s,
77 % of the time in the update.

``--load`` starts one busy-looping process per core beside the measurement, to see how the
thread counts behave on a loaded machine.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PREVIOUS = dict(n_envs=16, n_steps=256, batch_size=1024, n_epochs=10, net=256, foreach=False)
#: Candidates measured on the way (docs/agents.md): "wide" and "mid" were faster per step
#: and not solved in 2M steps. The shipped recipe is the Optuna search's best with the
#: left-right symmetric policy ("fast-lin-mirror" of agents/configs/recipes/full_range.yaml;
#: its learning rate does not change the work), which runs the network twice per sample;
#: "plain" is the same with SB3's MlpPolicy ("fast-lin"). "b256" and "b512" are "plain" with
#: larger minibatches: faster on CPUs where a gradient step's overhead dominates;
#: fast-lin-b256 did not solve in 1M steps on 2 seeds.
CANDIDATES = {
    "wide": dict(n_envs=256, n_steps=32, batch_size=4096, n_epochs=5, net=256),
    "mid": dict(n_envs=64, n_steps=64, batch_size=1024, n_epochs=10, net=128),
    "b256": dict(n_envs=64, n_steps=16, batch_size=256, n_epochs=3, net=64),
    "b512": dict(n_envs=64, n_steps=16, batch_size=512, n_epochs=3, net=64),
    "plain": dict(n_envs=64, n_steps=16, batch_size=128, n_epochs=3, net=64, policy="MlpPolicy"),
}
PINNED_PREVIOUS_RATE = 3690.0
PINNED_PREVIOUS_UPDATE_SHARE = 0.77
ENV = "CPABicycleFullRange-v1"


def shipped_recipe() -> dict:
    """The shipped full-range PPO recipe (config block) as keyword arguments."""
    from cpa_gym_agents.policies.algos import hyperparams

    hp = hyperparams("ppo", ENV)
    return dict(
        n_envs=int(hp["n_envs"]),
        n_steps=int(hp["n_steps"]),
        batch_size=int(hp["batch_size"]),
        n_epochs=int(hp["n_epochs"]),
        net=int(hp["policy_kwargs"]["net_arch"][0]),
        foreach=True,
        policy=hp.get("policy", "MlpPolicy"),
    )


def _model(recipe: dict, threads: int):
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from cpa_gym_agents.policies.algos import MIRROR_POLICY
    from cpa_gym_agents.task_ids import TRAINING_ENV_KWARGS
    from cpa_gym_agents.tasks import make_sb3_env
    from cpa_gym_agents.training.train import (
        foreach_optimizers,
        mirrored_policy,
        parse_args,
        quiet_logger,
    )

    torch.set_num_threads(threads)
    venv = VecNormalize(
        VecMonitor(make_sb3_env(ENV, recipe["n_envs"], 0, TRAINING_ENV_KWARGS[ENV]))
    )
    policy = recipe.get("policy", "MlpPolicy")
    kw = {"policy_kwargs": dict(net_arch=[recipe["net"]] * 2, log_std_init=-1.5)}
    if policy == MIRROR_POLICY:  # built as train.py builds it
        policy = mirrored_policy(parse_args(["--env", ENV]), venv, kw)
    model = PPO(
        policy,
        venv,
        n_steps=recipe["n_steps"],
        batch_size=recipe["batch_size"],
        n_epochs=recipe["n_epochs"],
        seed=0,
        device="cpu",
        verbose=0,
        **kw,
    )
    quiet_logger(model)
    if recipe.get("foreach", True):
        foreach_optimizers(model)
    clock = {"collect": 0.0, "update": 0.0}
    for name, attr in (("collect", "collect_rollouts"), ("update", "train")):
        inner = getattr(model, attr)

        def timed(*a, _inner=inner, _name=name, **k):
            t = time.perf_counter()
            out = _inner(*a, **k)
            clock[_name] += time.perf_counter() - t
            return out

        setattr(model, attr, timed)
    return model, clock


#: Fewest env steps timed per round: a recipe with short rollouts times more of them.
MIN_TIMED_STEPS = 8192


def measure(recipe: dict, threads: int, rollouts: int) -> dict:
    """Env steps per second of ``rollouts`` timed rollouts and updates of ``recipe`` on ``threads``
    torch threads (more if they are fewer than ``MIN_TIMED_STEPS`` env steps)."""
    model, clock = _model(recipe, threads)
    per = recipe["n_envs"] * recipe["n_steps"]
    rollouts = max(rollouts, -(-MIN_TIMED_STEPS // per))
    model.learn(per)  # warm-up rollout + update
    clock.update(collect=0.0, update=0.0)
    t = time.perf_counter()
    model.learn(per * rollouts, reset_num_timesteps=False)
    wall = time.perf_counter() - t
    return dict(
        rate=per * rollouts / wall, update=clock["update"] / wall, collect=clock["collect"] / wall
    )


def _burn(stop):
    while not stop.is_set():
        pass


def main(argv=None) -> int:
    """Run the benchmark and print its table; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--rollouts", type=int, default=2, help="timed rollouts per round")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--load", action="store_true", help="one busy process per core beside")
    a = ap.parse_args(argv)

    warnings.filterwarnings("ignore")
    from cpa_gym_agents.provenance import cpu_model

    configs = {("previous", t): PREVIOUS for t in a.threads}
    configs.update({("shipped", t): shipped_recipe() for t in a.threads})
    configs.update({("no-foreach", t): dict(shipped_recipe(), foreach=False) for t in a.threads})
    configs.update({(name, t): r for name, r in CANDIDATES.items() for t in a.threads})
    stop, burners = mp.Event(), []
    if a.load:
        burners = [mp.Process(target=_burn, args=(stop,)) for _ in range(os.cpu_count() or 2)]
        for p in burners:
            p.start()
    best: dict = {}
    try:
        for _ in range(a.rounds):
            for key, recipe in configs.items():
                m = measure(recipe, key[1], a.rollouts)
                if key not in best or m["rate"] > best[key]["rate"]:
                    best[key] = m
    finally:
        stop.set()
        for p in burners:
            p.join()
    print(
        f"CPU: {cpu_model()}, {os.cpu_count()} cores{', loaded (--load)' if a.load else ''}"
        f"; best of {a.rounds} rounds of {a.rollouts} rollouts"
    )
    print(
        f"{'recipe':<10} {'threads':>7} {'env-steps/s':>12} {'vs previous, 1 thread':>22} "
        f"{'update':>7} {'collect':>8}  recipe"
    )
    ref = best[("previous", a.threads[0])]["rate"]
    for (name, t), m in best.items():
        r = configs[(name, t)]
        print(
            f"{name:<10} {t:>7d} {m['rate']:>12,.0f} {m['rate'] / ref:>21.2f}x "
            f"{m['update']:>7.0%} {m['collect']:>8.0%}  {r}"
        )
    print(
        f"pinned: the previous recipe measured {PINNED_PREVIOUS_RATE:,.0f} env-steps/s with "
        f"{PINNED_PREVIOUS_UPDATE_SHARE:.0%} in the update (2-core AMD EPYC, idle); this "
        f"run: {ref:,.0f} ({ref / PINNED_PREVIOUS_RATE:.2f}x of that)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
