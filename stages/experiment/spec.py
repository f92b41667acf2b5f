"""What an experiment is, as data: :class:`Experiment`, and the two that occplan ships.

A spec names the sequences, the rows (every registered model unless it names some, the
non-learned fills), the drives, the ablation variants and what the report holds; the runner
(:mod:`stages.experiment.runner`) turns it into steps. :data:`TABLE1` is ``make
reproduce-table1``, :data:`ABLATIONS` is ``make reproduce-ablations``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from stages.core.catalog import FILL_DISPLAY
from stages.io.semantickitti import SEMANTICKITTI_LABELLED, SEMANTICKITTI_VALIDATION
from stages.planning.modes import DEFAULT_MODE

#: Sequences whose train splits train the models and whose test splits are scored.
SEQS: tuple[int, ...] = (0, 2, 3)
#: The held-out sequence: a town generated from a seed no training sequence uses (synthetic),
#: or a KITTI-360 drive the paper does not train on (real data).
HELDOUT_SEQ = 9


@dataclass(frozen=True)
class DriveRow:
    """One log-replay drive of every test split (``occplan drive``).

    Attributes
    ----------
    row : str
        Its name in ``results/drive.md``.
    layer : str
        ``lidar``, ``gt`` or ``pred``.
    model : str or None
        The registered model whose predictions are planned on (``pred``).
    mode : str
        The planner's mode (``argmax`` or ``risk``; a model's risk drive reads its calibration).
    """

    row: str
    layer: str
    model: str | None
    mode: str

    @property
    def key(self) -> str:
        """File key: ``drive_<key>_seqNN.h5``."""
        return self.row.split(",")[0].lower() + ("" if self.mode == DEFAULT_MODE else f"_{self.mode}")

    @property
    def label(self) -> str:
        """Its row in the drive table: ``Ours (argmax)``."""
        return f"{self.row} ({self.mode})"


@dataclass(frozen=True)
class Variant:
    """A training beside the tables' models: an ablation (config overrides) or another seed.

    Attributes
    ----------
    key : str
        File key: ``models/<key>.h5``, ``data/<key>_seqNN.h5``.
    row : str
        Its row in the tables.
    model : str
        The registered model it configures.
    overrides : mapping
        Config overrides of the model (empty: the model as it is).
    seed : int or None
        Training seed (None: the preset's, 0).
    """

    key: str
    row: str
    model: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    seed: int | None = None


@dataclass(frozen=True)
class Experiment:
    """An experiment of ``occplan reproduce``.

    Attributes
    ----------
    name : str
        ``table1`` or ``ablations``: which report the runner writes.
    sequences : tuple of int
        Train on their train splits, score their test splits.
    heldout : int or None
        Scored on every frame, never trained on (None: no held-out table).
    models : tuple of str or None
        The rows' models, in table order; None: every registered model.
    fills : tuple of str
        Non-learned fills scored as rows.
    drives : tuple of DriveRow
        Log-replay drives over the test splits.
    drive_differences : tuple of (name, base label, other label)
        Paired differences of two drives in ``drive.md``.
    video : bool
        A video of the first model's risk-aware drive through seq 0's first test turn.
    risk_models : tuple of str
        Table models that also get a risk-aware row (``plan --mode risk``), calibrated on the
        training sequences' val splits.
    reliability : bool
        Calibrate every table model on val and check its calibration on the test splits
        (``occplan reliability``): ``reliability.md`` and ``reliability.png``.
    mask_ablation : bool
        Also plan and score every row of the test splits with the mask before issue 24
        (``mask_legacy.*``): what the mask fix bought, apart from the risk-aware planner.
    variants : tuple of Variant
        Trainings beside the models (ablations); their seeds come from ``seeded``.
    seeded : tuple of str
        Models trained with the extra seeds (``RunOptions.seeds``).
    cleanup : bool
        Also score every table row's maps cleaned (``occplan clean``).
    val_diagnosis : bool
        Diagnose every row on val (map quality at the frames' size).
    scored : tuple of int or None
        The sequences Table 1 scores (their ``score_split``); None: ``sequences``. A sequence
        scored here and not in ``sequences`` is never trained or calibrated on.
    score_split : str
        The split of ``scored`` that Table 1, the drives and the calibration check read
        (``test``: the location split; ``all``: every frame of a held-out sequence).
    """

    name: str
    sequences: tuple[int, ...] = SEQS
    heldout: int | None = HELDOUT_SEQ
    models: tuple[str, ...] | None = None
    fills: tuple[str, ...] = tuple(FILL_DISPLAY)
    drives: tuple[DriveRow, ...] = ()
    drive_differences: tuple[tuple[str, str, str], ...] = ()
    video: bool = False
    risk_models: tuple[str, ...] = ()
    reliability: bool = False
    mask_ablation: bool = False
    variants: tuple[Variant, ...] = ()
    seeded: tuple[str, ...] = ()
    cleanup: bool = False
    val_diagnosis: bool = False
    scored: tuple[int, ...] | None = None
    score_split: str = "test"

    @property
    def table_sequences(self) -> tuple[int, ...]:
        """The sequences Table 1 scores."""
        return self.scored if self.scored is not None else self.sequences

    @property
    def table_frames_text(self) -> str:
        """What Table 1 scores, in words: ``test split of seqs 0, 2, 3``, ``every frame of seq 8``."""
        seqs = ", ".join(map(str, self.table_sequences))
        plural = "s" if len(self.table_sequences) > 1 else ""
        if self.score_split == "all":
            return f"every frame of seq{plural} {seqs}"
        return f"{self.score_split} split of seq{plural} {seqs}"


@dataclass(frozen=True)
class RunOptions:
    """How an experiment runs (``occplan reproduce``'s options)."""

    preset: str = "quick"
    kitti360: Path | None = None
    data: Path = Path("data")
    models: Path = Path("models")
    results: Path = Path("results")
    force: bool = False
    workers: int = 2
    device: str = "auto"
    synth_frames: int | None = None
    heldout_frames: int | None = None
    azimuth_res_deg: float | None = None
    size_px: int = 256
    m_per_px: float = 0.4
    epochs: int | None = None
    fps_runs: int = 20
    #: A SemanticKITTI root (``sequences/NN/``): the frames are rendered from it
    #: (:data:`TABLE1_SEMANTICKITTI`), not from KITTI-360 or the synthetic town.
    semantickitti: Path | None = None
    #: Seeds of each ``seeded`` model in the ablations (seed 0 is the tables').
    seeds: int = 3
    #: A release folder (``weights/``): its generators and calibrations replace training and
    #: calibrating (``make reproduce-table1 FROM=weights``).
    from_weights: Path | None = None


_OURS, _OURS_RISK = (
    DriveRow("Ours", "pred", "ours", "argmax"),
    DriveRow("Ours, risk-aware", "pred", "ours", "risk"),
)
_OL = DriveRow("OL", "lidar", None, "argmax")

#: ``make reproduce-table1``: Tables 1 and 2, the held-out table, the drives.
TABLE1 = Experiment(
    "table1",
    drives=(_OL, DriveRow("GT", "gt", None, "argmax"), _OURS, _OURS_RISK),
    drive_differences=(
        ("Ours risk-aware - Ours argmax", _OURS.label, _OURS_RISK.label),
        ("Ours risk-aware - OL", _OL.label, _OURS_RISK.label),
        ("Ours argmax - OL", _OL.label, _OURS.label),
    ),
    video=True,
    risk_models=("ours",),
    reliability=True,
    mask_ablation=True,
)

#: ``make reproduce-table1 DATASET=semantickitti``: the same rows, trained (and calibrated, and
#: every model choice made) on sequences 00-07 and 09-10, whose location splits give train and
#: val; Table 1, the drives and the calibration check on every frame of sequence 08 (the
#: dataset's validation sequence: SemanticKITTI's test labels, 11-21, are not public), scored
#: once. No held-out table: seq 08 is one.
TABLE1_SEMANTICKITTI = replace(
    TABLE1,
    sequences=tuple(s for s in SEMANTICKITTI_LABELLED if s != SEMANTICKITTI_VALIDATION),
    heldout=None,
    scored=(SEMANTICKITTI_VALIDATION,),
    score_split="all",
)

#: The paper's model: ours without occplan's L1 to the target (the reference of the ablations).
PAPER = "Paper's model"

#: ``make reproduce-ablations``: the paper's model and its ablations (each changes one thing
#: from it), seeds of ours, the best baseline and DeepFillv2 (whose quick training once
#: depended on its seed), cleaned maps, a val diagnosis; test scored once.
ABLATIONS = Experiment(
    "ablations",
    heldout=None,
    variants=(
        Variant("ours_paper", PAPER, "ours", {"w_target": 0.0}),
        Variant("ours_paper_no_nce", "Paper's w/o PatchNCE", "ours", {"w_target": 0.0, "w_nce": 0.0}),
        Variant("ours_paper_no_l1", "Paper's w/o inpainting L1", "ours", {"w_target": 0.0, "w_l1": 0.0}),
        Variant("ours_paper_one_d", "Paper's, 1 D scale", "ours", {"w_target": 0.0, "num_d": 1}),
        Variant("ours_paper_unet", "Paper's, U-Net G", "ours", {"w_target": 0.0, "generator": "unet"}),
    ),
    seeded=("ours", "pix2pixhd", "deepfillv2"),
    cleanup=True,
    val_diagnosis=True,
)

#: Seeds trained beside seed 0 (``RunOptions.seeds - 1`` of them).
EXTRA_SEEDS: tuple[int, ...] = (1, 2)
