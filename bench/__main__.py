"""The bench entry point: `python -m bench COMMAND [ARGS]`; `python -m bench COMMAND -h` gives a command's options.

Each command's module is imported only when it runs, so a missing or broken one leaves the others usable.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# command -> (module with `main(argv)`, one-line help)
COMMANDS = {
    "env": ("bench.env_throughput", "env-only steps/s of every registered env at several N, with references"),
    "sweep": ("bench.sweep_efficiency", "the cost of a vmapped sweep of K members against one run"),
    "scaling": ("bench.scaling", "one program on all devices against one device: a sharded sweep, sharded envs"),
    "floor": ("bench.floor", "FLOPs and bytes per env step and the H100 rates they allow"),
    "brax": ("bench.brax_peers", "brax's own SAC and PPO on an env of ours, judged by our greedy evaluation"),
    "report": ("bench.report", "bench/REPORT.md from the results files"),
}


def main(argv: list[str] | None = None) -> int:
    """Run the command; the exit status is its `main`'s where that returns an int, else 0."""
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        # The command's own parser reads its arguments (and -h), so this one passes them all through.
        commands.add_parser(name, help=help_text, add_help=False)
    args, rest = parser.parse_known_args(sys.argv[1:] if argv is None else argv)
    module_name = COMMANDS[args.command][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name != module_name:
            raise
        parser.exit(2, f"python -m bench {args.command}: {module_name} is not there yet ({error})\n")
    result = module.main(rest)
    return result if isinstance(result, int) else 0


if __name__ == "__main__":
    sys.exit(main())
