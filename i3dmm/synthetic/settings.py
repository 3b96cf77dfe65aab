"""Settings of the synthetic raw-scan generator (config section ``synth``)."""

from __future__ import annotations

from dataclasses import dataclass

from i3dmm.contract import HAIRSTYLES
from i3dmm.synthetic.defects import DefectRates
from i3dmm.synthetic.face import EXPRESSIONS


@dataclass(frozen=True)
class SynthConfig:
    """Settings of the synthetic raw-scan generator (config section ``synth``)."""

    #: Output folder (used by the workflow rule; ``generate_dataset`` takes ``out_dir``).
    out: str = "results/synth"
    #: Seed; same seed and settings give byte-identical files.
    seed: int = 0
    #: Number of training subjects (ids s01, s02, ...).
    n_train_subjects: int = 6
    #: Number of unseen test subjects (numbered after the training subjects).
    n_test_subjects: int = 2
    #: Expressions of every training subject in its own hairstyle (first should be neutral).
    train_expressions: tuple[str, ...] = ("neutral", "mouth_open", "smile", "frown")
    #: Expressions of the test subjects; must not occur in ``train_expressions``.
    test_expressions: tuple[str, ...] = ("surprise", "pucker")
    #: Extra neutral scans of every training subject in these hairstyles.
    extra_hairstyles: tuple[str, ...] = ("cap1", "cap2")
    #: Every ``long_every``-th subject has long hair as its own hairstyle (0: nobody).
    long_every: int = 3
    #: Short-haired training subjects with an odd number also get a neutral ``long`` scan.
    extra_long: bool = True
    #: Target vertex count of a raw scan (each scan draws within +-10%).
    vertices: int = 30000
    #: Texture image side length in pixels.
    texture_size: int = 1024
    #: Front photo size in pixels.
    image_width: int = 1024
    image_height: int = 1280
    #: Surface noise (standard deviation along the normal, mm) on skin and in hair.
    noise_mm: float = 0.25
    hair_noise_mm: float = 1.2
    #: Random pose: rotation up to this many degrees about each axis, translation up to this (mm).
    max_rotation_deg: float = 30.0
    max_translation_mm: float = 100.0
    #: Noise of the 2D face landmarks (pixels, per coordinate) and of 3D landmarks (mm).
    face_2d_noise_px: float = 1.0
    landmark_noise_mm: float = 1.0
    #: Fraction of scans written in centimetres instead of millimetres.
    cm_fraction: float = 0.1
    #: Fraction of scans with ``face_3d`` instead of ``face_2d``.
    face_3d_fraction: float = 0.1
    #: Fraction of scans with neither (image + camera only: "detect the landmarks").
    detect_fraction: float = 0.0
    #: Maximum number of small disconnected debris pieces (floaters 4-40 mm off the surface,
    #: half of them around the head) per scan.
    debris: int = 4
    #: Head tilt on the neck, degrees, drawn uniformly per scan: (most extended, most flexed);
    #: > 0 bends the chin towards the chest.
    head_tilt_deg: tuple[float, float] = (-12.0, 20.0)
    #: Fractions of scans with each scanner defect.
    defects: DefectRates = DefectRates()

    def check(self) -> None:
        """Raise ``ValueError`` naming the first bad field."""
        for name in ("train_expressions", "test_expressions"):
            bad = [e for e in getattr(self, name) if e not in EXPRESSIONS]
            if bad:
                raise ValueError(f"{name}: unknown expressions {bad}; choose from {EXPRESSIONS}")
        if not self.train_expressions:
            raise ValueError("train_expressions must not be empty")
        both = set(self.train_expressions) & set(self.test_expressions)
        if both:
            raise ValueError(f"test_expressions must be unseen in training, both have {both}")
        bad = [h for h in self.extra_hairstyles if h not in HAIRSTYLES]
        if bad:
            raise ValueError(f"extra_hairstyles: unknown hairstyles {bad}")
        if self.n_train_subjects < 0 or self.n_test_subjects < 0:
            raise ValueError("n_train_subjects and n_test_subjects must be >= 0")
        if self.n_train_subjects + self.n_test_subjects < 1:
            raise ValueError("n_train_subjects + n_test_subjects must be at least 1")
        if self.n_train_subjects + self.n_test_subjects > 99:
            raise ValueError("at most 99 subjects (ids s01..s99)")
        if not 5000 <= self.vertices <= 500000:
            raise ValueError(f"vertices must be in [5000, 500000], got {self.vertices}")
        if not 64 <= self.texture_size <= 8192:
            raise ValueError(f"texture_size must be in [64, 8192], got {self.texture_size}")
        if min(self.image_width, self.image_height) < 32:
            raise ValueError("image_width and image_height must be at least 32")
        for name in ("cm_fraction", "face_3d_fraction", "detect_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.face_3d_fraction + self.detect_fraction > 1.0:
            raise ValueError("face_3d_fraction + detect_fraction must be <= 1")
        for name in ("noise_mm", "hair_noise_mm", "face_2d_noise_px", "landmark_noise_mm"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.max_rotation_deg <= 180 or self.max_translation_mm < 0:
            raise ValueError("max_rotation_deg must be in [0, 180], max_translation_mm >= 0")
        if self.long_every < 0 or self.debris < 0:
            raise ValueError("long_every and debris must be >= 0")
        lo, hi = self.head_tilt_deg
        if not -20.0 <= lo <= hi <= 25.0:
            raise ValueError(f"head_tilt_deg must be (lo, hi) in [-20, 25], got {(lo, hi)}")
        self.defects.check()
