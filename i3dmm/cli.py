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


def _train(args: argparse.Namespace) -> None:
    from i3dmm.io import read_sheet
    from i3dmm.log import setup_logging
    from i3dmm.model import ModelConfig
    from i3dmm.train import TrainConfig, run_training

    cfg = load_yaml(args.config) if args.config else {}
    model_cfg = from_mapping(ModelConfig, cfg.get("model"))
    train_cfg = from_mapping(TrainConfig, cfg.get("train"))
    if args.threads is not None:
        train_cfg = from_mapping(TrainConfig, dict(cfg.get("train") or {}, threads=args.threads))
    setup_logging(args.log, "i3dmm.train")
    sheet = read_sheet(args.sheet)
    train = sheet[sheet["split"] == "train"]["scan"]
    samples = {s: Path(args.samples) / f"{s}.npz" for s in train}
    out = Path(args.out)
    resume = Path(args.resume) if args.resume else out / "resume" / "last.pt"
    run_training(model_cfg, train_cfg, sheet, samples, out, resume, device=args.device)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="i3dmm", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("synth", help="generate synthetic raw head scans with scans.tsv")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--config", help="config YAML with a 'synth' section")
    p.add_argument("--seed", type=int, help="override synth.seed")
    p.set_defaults(func=_synth)

    p = sub.add_parser(
        "train",
        help="train the model on the split == train scans (also under torchrun for DDP)",
    )
    p.add_argument("--sheet", required=True, help="scan sheet (scans.tsv)")
    p.add_argument("--samples", required=True, help="folder with {scan}.npz sample files")
    p.add_argument("--out", required=True, help="output folder (model.pt, losses.csv, ...)")
    p.add_argument("--config", help="YAML/JSON with 'model' and 'train' sections")
    p.add_argument("--resume", help="resume checkpoint path (default OUT/resume/last.pt)")
    p.add_argument("--threads", type=int, help="override train.threads")
    p.add_argument("--device", help="cpu or cuda (default: cuda if available)")
    p.add_argument("--log", help="log file")
    p.set_defaults(func=_train)

    return parser


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
