"""The ``i3dmm`` command line: thin wrappers around library functions."""

from __future__ import annotations

import argparse
from pathlib import Path

from i3dmm.config import from_mapping, load_yaml


def _synth(args: argparse.Namespace) -> None:
    from i3dmm.synthetic import SynthConfig, generate_dataset

    section = load_yaml(args.config).get("synth", {}) if args.config else {}
    if args.seed is not None:
        section = dict(section, seed=args.seed)
    section.pop("out", None)
    cfg = from_mapping(SynthConfig, section)
    sheet = generate_dataset(cfg, Path(args.out))
    print(f"wrote {len(sheet)} scans to {Path(args.out) / 'scans.tsv'}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="i3dmm", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("synth", help="generate synthetic raw head scans with scans.tsv")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--config", help="config YAML with a 'synth' section")
    p.add_argument("--seed", type=int, help="override synth.seed")
    p.set_defaults(func=_synth)

    return parser


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
