"""Settings of the preprocessing stage: the ``preprocess`` section of the config."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from i3dmm.preprocess.align_config import AlignConfig
from i3dmm.preprocess.closing import CloseConfig
from i3dmm.preprocess.crop import CropConfig
from i3dmm.preprocess.qa import QAConfig


@dataclass(frozen=True)
class PreprocessConfig:
    """Config section ``preprocess``: one sub-section per step."""

    crop: CropConfig = field(default_factory=CropConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    close: CloseConfig = field(default_factory=CloseConfig)
    qa: QAConfig = field(default_factory=QAConfig)
    #: A training scan whose preprocessing fails: ``exclude`` leaves it out of alignment and
    #: training (listed in results/qa/preprocess_status.tsv; it comes back once its files or
    #: the failed step's settings change), ``stop`` keeps it in, so its failure stops them.
    failed_training_scans: Literal["exclude", "stop"] = "exclude"
