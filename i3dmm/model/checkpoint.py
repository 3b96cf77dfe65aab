"""A trained model on disk: the latent index of the training scans and the checkpoint loader.

Loading a model needs only this module, :mod:`i3dmm.model.networks` and
:mod:`i3dmm.model.latents`, never the training code.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch

from i3dmm import io
from i3dmm.config import from_mapping
from i3dmm.contract import COLOR_HAIRSTYLES, HAIRSTYLES, color_hairstyle
from i3dmm.model.latents import LATENT_TABLES, LatentTables
from i3dmm.model.losses import LossWeights
from i3dmm.model.networks import I3DMM, ModelConfig

if TYPE_CHECKING:
    import pandas as pd

CHECKPOINT_FORMAT = 1


# ---------------------------------------------------------------------------------------------
# Sheet-to-latent index


@dataclass(frozen=True)
class LatentIndex:
    """Which latent-table rows each training scan uses.

    ``subjects``/``expressions`` sorted; ``hairstyles`` = contract HAIRSTYLES (geoH rows),
    ``color_hairstyles`` = COLOR_HAIRSTYLES (colH rows); ``scans`` sorted training scan ids
    (row order of the ear points); ``meta`` scan -> {subject, expression, hairstyle}.
    """

    subjects: tuple[str, ...]
    expressions: tuple[str, ...]
    scans: tuple[str, ...]
    meta: Mapping[str, Mapping[str, str]]
    hairstyles: tuple[str, ...] = HAIRSTYLES
    color_hairstyles: tuple[str, ...] = COLOR_HAIRSTYLES

    @classmethod
    def from_sheet(cls, sheet: pd.DataFrame) -> LatentIndex:
        """Build from the ``split == train`` rows of a scan sheet."""
        for col in ("scan", "subject", "expression", "hairstyle", "split"):
            if col not in sheet.columns:
                raise ValueError(f"sheet lacks column {col!r}")
        train = sheet[sheet["split"] == "train"]
        if len(train) == 0:
            raise ValueError("sheet has no split == train scans")
        bad = sorted(set(train["hairstyle"]) - set(HAIRSTYLES))
        if bad:
            raise ValueError(f"sheet has hairstyles {bad}, expected {HAIRSTYLES}")
        meta = {
            str(r.scan): {
                "subject": str(r.subject),
                "expression": str(r.expression),
                "hairstyle": str(r.hairstyle),
            }
            for r in train.itertuples()
        }
        return cls(
            subjects=tuple(sorted(set(train["subject"]))),
            expressions=tuple(sorted(set(train["expression"]))),
            scans=tuple(sorted(meta)),
            meta=meta,
        )

    def rows(self, scan: str) -> dict[str, int]:
        """Table rows of one training scan: {geo_id, geo_ex, geo_h, col_id, col_h}."""
        if scan not in self.meta:
            raise ValueError(f"scan {scan!r} is not a training scan of this model")
        m = self.meta[scan]
        return self.rows_for(m["subject"], m["expression"], m["hairstyle"])

    def rows_for(self, subject: str, expression: str, hairstyle: str) -> dict[str, int]:
        """Table rows for names (ValueError naming an unknown subject/expression/hairstyle)."""
        for what, value, known in (
            ("subject", subject, self.subjects),
            ("expression", expression, self.expressions),
            ("hairstyle", hairstyle, self.hairstyles),
        ):
            if value not in known:
                raise ValueError(f"{what} {value!r} is not in the model's {what}s {known}")
        sid = self.subjects.index(subject)
        return {
            "geo_id": sid,
            "geo_ex": self.expressions.index(expression),
            "geo_h": self.hairstyles.index(hairstyle),
            "col_id": sid,
            "col_h": self.color_hairstyles.index(color_hairstyle(hairstyle)),
        }

    def ids(self, scans: list[str], device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
        """Row indices for ``scans``: {table: (B,) long} for :meth:`LatentTables.codes`."""
        rows = [self.rows(s) for s in scans]
        return {
            k: torch.tensor([r[k] for r in rows], dtype=torch.long, device=device)
            for k in LATENT_TABLES
        }

    def to_json(self) -> dict:
        """JSON form (``results/model/index.json``): names -> rows, and every scan's rows."""
        return {
            "subjects": list(self.subjects),
            "expressions": list(self.expressions),
            "hairstyles": list(self.hairstyles),
            "color_hairstyles": list(self.color_hairstyles),
            "scans": {
                s: dict(self.meta[s], color_hairstyle=color_hairstyle(self.meta[s]["hairstyle"]))
                | self.rows(s)
                | {"row": i}
                for i, s in enumerate(self.scans)
            },
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> LatentIndex:
        meta = {
            s: {k: v[k] for k in ("subject", "expression", "hairstyle")}
            for s, v in data["scans"].items()
        }
        return cls(
            subjects=tuple(data["subjects"]),
            expressions=tuple(data["expressions"]),
            scans=tuple(sorted(meta)),
            meta=meta,
            hairstyles=tuple(data["hairstyles"]),
            color_hairstyles=tuple(data["color_hairstyles"]),
        )


@dataclass
class Checkpoint:
    """A trained model loaded by :func:`load_checkpoint` (eval mode, on ``device``).

    ``latents`` holds the trained tables, ``ear_points`` (n_scans, 2, 3), ``index`` maps sheet
    names to rows, ``config`` = {"model": ..., "train": ...} as trained, ``history`` the
    per-epoch losses, ``landmarks`` (n_scans, 16, 3) the training scans' landmarks (NaN rows for
    covered ears; None in models trained before they were stored).
    """

    model: I3DMM
    latents: LatentTables
    index: LatentIndex
    config: dict
    ear_points: torch.Tensor
    history: list[dict]
    epoch: int
    landmarks: torch.Tensor | None = None

    def codes(self, scans: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Trained codes of training scans: z_geo (B, Dg), z_col (B, Dc)."""
        device = self.ear_points.device
        with torch.no_grad():
            return self.latents.codes(self.index.ids(list(scans), device))

    def loss_weights(self) -> LossWeights:
        """The loss weights the model was trained with (config ``train.loss``)."""
        return from_mapping(LossWeights, self.config.get("train", {}).get("loss", {}))

    def mean_codes(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean over the training scans of their codes: z_geo (Dg,), z_col (Dc,)."""
        z_geo, z_col = self.codes(list(self.index.scans))
        return z_geo.mean(0), z_col.mean(0)

    def reference_landmarks(self) -> torch.Tensor:
        """Where the training scans' landmarks land in the reference, on average: (16, 3)
        (:func:`i3dmm.model.prior.reference_landmarks`). ValueError without ``landmarks``."""
        from i3dmm.model.prior import reference_landmarks

        if self.landmarks is None:
            raise ValueError(
                "the model stores no training landmarks (trained before they were stored): "
                "retrain it, or fit without the landmark term (fit.landmark: 0)"
            )
        z_geo, _ = self.codes(list(self.index.scans))
        return reference_landmarks(self.model, z_geo, self.landmarks, self.ear_points)


def load_checkpoint(path: str | os.PathLike, device: torch.device | str = "cpu") -> Checkpoint:
    """Load ``results/model/model.pt`` (or a resume checkpoint) as a :class:`Checkpoint`."""
    data = io.load_torch(path, map_location=str(device))
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{str(path)!r} is not an i3dmm checkpoint (format {CHECKPOINT_FORMAT})")

    model_cfg = from_mapping(ModelConfig, data["config"]["model"])
    index = LatentIndex.from_json(data["index"])
    model = I3DMM(model_cfg)
    model.load_state_dict(data["model"])
    latents = LatentTables(
        len(index.subjects),
        len(index.expressions),
        len(index.hairstyles),
        len(index.color_hairstyles),
        model_cfg,
    )
    latents.load_state_dict(data["latents"])
    model.to(device).eval()
    latents.to(device).eval()
    ckpt = Checkpoint(
        model=model,
        latents=latents,
        index=index,
        config=data["config"],
        ear_points=data["ear_points"].to(device),
        history=data["history"],
        epoch=data["epoch"],
        landmarks=data["landmarks"].to(device) if data.get("landmarks") is not None else None,
    )
    model.trained_clamp = ckpt.loss_weights().clamp
    return ckpt
