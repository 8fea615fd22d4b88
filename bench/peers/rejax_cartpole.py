"""rejax 0.1.3 DQN on gymnax CartPole-v1 with rejax's published CartPole DQN config.

Run with the peer venv (see bench/peers/README.md), never the project's environment:

    bench/.venv-peers/bin/python bench/peers/rejax_cartpole.py --seed 0 [--cache-dir DIR]

Prints ONE JSON line on stdout (schema in bench/peers/README.md). Progress goes to stderr. The
timing, the greedy evaluation and the compilation cache are `rejax_dqn.py`'s.
"""

from __future__ import annotations

from rejax_dqn import parser, run

# rejax's published CartPole-v1 DQN hyper-parameters: `dqn:` in configs/gymnax/cartpole.yaml of
# the rejax repository (github.com/keraJLi/rejax), the config set that matches rejax 0.1.3's field
# names (num_epochs, polyak). The yaml is not shipped in the wheel, so it is written out here.
# target_update_freq is commented out in the yaml, so rejax's default (1: a polyak update every
# train iteration) applies.
PUBLISHED_DQN_CONFIG = {
    "env": "CartPole-v1",
    "agent": "DuelingQNetwork",
    "agent_kwargs": {"activation": "swish"},
    "num_envs": 10,
    "buffer_size": 50_000,
    "fill_buffer": 5_000,
    "batch_size": 100,
    "max_grad_norm": 10,
    "learning_rate": 0.001,
    "num_epochs": 5,
    "total_timesteps": 100_000,
    "eval_freq": 2_500,
    "polyak": 0.98,
    "eps_start": 1,
    "eps_end": 0.05,
    "exploration_fraction": 0.5,
    "gamma": 0.99,
    "ddqn": True,
    "normalize_observations": False,
}


def main(argv: list[str] | None = None) -> dict:
    args = parser(__doc__.split("\n\n")[0], PUBLISHED_DQN_CONFIG).parse_args(argv)
    return run(PUBLISHED_DQN_CONFIG, "CartPole-v1", 500.0, args)


if __name__ == "__main__":
    main()
