"""What each rule of workflow/rules/synth.smk does, file to file."""

from __future__ import annotations

import logging
import os
from pathlib import Path

from i3dmm import io
from i3dmm.synthetic.contact_sheet import contact_sheet
from i3dmm.synthetic.generator import SynthConfig, generate_dataset

log = logging.getLogger(__name__)


def run_synth(*, cfg: SynthConfig, out_sheet: str | os.PathLike) -> None:
    """The synthetic raw scans, their sheet ``out_sheet`` and the truth next to it."""
    sheet = generate_dataset(cfg, Path(out_sheet).parent)
    log.info("wrote %d scans to %s", len(sheet), out_sheet)


def run_contact_sheet(*, sheet: str | os.PathLike, out: str | os.PathLike) -> None:
    """A grid of front and back renders of every raw scan of ``sheet`` (PNG)."""
    table = io.read_sheet(sheet)
    io.write_image(out, contact_sheet(table))
    log.info("contact sheet of %d scans", len(table))
