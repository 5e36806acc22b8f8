"""
``recog``: one command line with a subcommand per pipeline step.

This module only assembles the parser: each subcommand's flags and what it runs are in
``tools.commands`` (one module per concern), the policies they apply in the layers below.

Every failure the core can name (a RecogError) is printed as ``recog <cmd>: error: ...`` and
exits with status 2; nothing is dropped silently.
"""
from __future__ import annotations

import argparse
import sys

from .commands import adaptation, data, running, training
from ..common.errors import RecogError

# in the order ``recog --help`` lists them: the pipeline's steps
_PARSERS = [data.add_synth, data.add_mirror, data.add_bag, data.add_plot, data.add_dataset,
            training.add_train, adaptation.add_adapt, adaptation.add_sites, training.add_eval,
            training.add_calibrate, running.add_replay, running.add_demo, running.add_bench,
            running.add_soak, running.add_params]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="recog", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for adder in _PARSERS:
        adder(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except RecogError as error:
        print(f"recog {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"recog {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
