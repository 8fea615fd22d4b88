"""rejax 0.1.3 DQN on gymnax Acrobot-v1: rejax's published Acrobot DQN config with hard target copies.

Run with the peer venv (see bench/peers/README.md), never the project's environment:

    bench/.venv-peers/bin/python bench/peers/rejax_acrobot.py --seed 0 [--cache-dir DIR] [--polyak 0.99]

Prints ONE JSON line on stdout (schema in bench/peers/README.md); the target is a mean greedy
return of -100 over the 128 evaluation episodes. Progress goes to stderr. The timing, the greedy
evaluation and the compilation cache are `rejax_dqn.py`'s.

The config: rejax's published one plus `polyak = 0`. The yaml sets `target_update_freq: 200` but
no `polyak`, so rejax 0.1.3's default 0.99 applies: every 200 env steps the target moves 1 % of
the way to the online network, and the run does not reach -100 in its 100k steps. With polyak 0
each of those updates is a hard copy (the classic DQN target) and it does. `--polyak 0.99` runs
the published config as shipped.
"""

from __future__ import annotations

from rejax_dqn import parser, run

# rejax's published Acrobot-v1 DQN hyper-parameters: `dqn:` in configs/gymnax/acrobot.yaml of the
# rejax repository (github.com/keraJLi/rejax), the config set that matches rejax 0.1.3's field
# names. The yaml is not shipped in the wheel, so it is written out here.
PUBLISHED_DQN_CONFIG = {
    "env": "Acrobot-v1",
    "agent": "DuelingQNetwork",
    "agent_kwargs": {"activation": "swish"},
    "num_envs": 10,
    "buffer_size": 10_000,
    "fill_buffer": 1_000,
    "batch_size": 100,
    "max_grad_norm": 10,
    "learning_rate": 0.001,
    "num_epochs": 5,
    "total_timesteps": 100_000,
    "eval_freq": 2_500,
    "target_update_freq": 200,
    "eps_start": 1,
    "eps_end": 0.05,
    "exploration_fraction": 0.5,
    "gamma": 0.99,
    "ddqn": True,
    "normalize_observations": False,
}
# What the race runs: hard target copies every target_update_freq env steps.
RACE_POLYAK = 0.0
TARGET_RETURN = -100.0


def main(argv: list[str] | None = None) -> dict:
    p = parser(__doc__.split("\n\n")[0], PUBLISHED_DQN_CONFIG)
    p.add_argument("--polyak", type=float, default=RACE_POLYAK,
                   help="target update rate at each target update (0: hard copy; rejax's default 0.99)")
    args = p.parse_args(argv)
    return run(PUBLISHED_DQN_CONFIG | {"polyak": args.polyak}, "Acrobot-v1", TARGET_RETURN, args)


if __name__ == "__main__":
    main()
