"""``TrainConfig``: every setting of a training run (``hgloc train``'s options, ``config.json``)."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from dataclasses import dataclass

from hgloc.core.devices import DEVICES
from hgloc.core.errors import HglocError
from hgloc.core.options import (
    Check,
    at_least,
    check_fields,
    in_range,
    option,
    parse_ints,
    parse_size,
    positive,
)
from hgloc.core.progress import as_mode, progress_option
from hgloc.data.prepare.stats import FALLBACK_BETA
from hgloc.data.splits import parse_val
from hgloc.losses import LOSSES
from hgloc.models.registry import resolve_options
from hgloc.paper import (
    BATCH_SIZE,
    CROP_SIZE,
    EPOCHS,
    LR,
    LR_GAMMA,
    PAPER_BETA_SOURCE,
    PAPER_TEST_BETA,
    WEIGHT_DECAY,
    lr_milestones,
    paper_test_beta,
)
from hgloc.training.precision import PRECISIONS

__all__ = ["BETA_SOURCES", "TrainConfig", "parse_beta"]

#: ``config.json``'s ``beta_source``: a given number, the training poses' rule (the default),
#: or the per-scene values derived from the paper's test results (``--beta paper``).
BETA_SOURCES = ("given", "training poses", PAPER_BETA_SOURCE)


def parse_beta(text: str, words: tuple[str, ...] = ("paper",)) -> float | str:
    """Parse ``--beta``: a number, or one of ``words``.

    ``words`` is ``paper`` alone for ``hgloc train``; the recipes' table1 adds ``grid``.

    Args:
        text: the flag's value; words are matched ignoring case and surrounding spaces.
        words: the words accepted besides a number.

    Returns:
        The word (lower case), or the number as a float.

    Raises:
        argparse.ArgumentTypeError: neither a number nor one of ``words`` (argparse's usage
            error).
    """
    word = str(text).strip().lower()
    if word in words:
        return word
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number or {' or '.join(words)}, got {text!r}"
        ) from None


_NON_NEGATIVE = at_least(0, "0 or more", integer=False)
_BETA = Check(lambda v: v == "paper" or positive().test(v), "positive (a number > 0) or 'paper'")
_SIZE = Check(
    lambda v: len(v) == 2 and all(isinstance(s, int) and s >= 1 for s in v),
    "two positive integers (H, W)",
)


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs; saved as ``RUN/config.json``; ``hgloc train``'s options.

    Defaults are the paper's: Adam (0.9, 0.99), weight decay 1e-5, batch 40, lr 1e-3 for
    50 epochs, 1e-4 for 40 and 1e-5 for 30 (milestones at 50/120 and 90/120 of ``epochs``
    unless given), dropout 0.5, random 224x224 crops. ``val`` holds frames out of the
    training split (``none``, ``auto``, ``seq-N[,seq-M]``, see :mod:`hgloc.data.splits`);
    ``monitor_test`` records test-split errors every ``eval_every`` epochs, for curves only.
    Each field's help text is its ``--help`` line (:mod:`hgloc.core.options`).
    """

    data: str = option(help="folder written by 'hgloc prepare'")
    scene: str = option(help="scene name inside --data")
    out: str = option(
        help="run folder for config.json, metrics.jsonl, last.pt, final.pt (and best.pt with --val)"
    )
    model: str = option("hourglasssum-pose", help="model preset (see 'hgloc models')")
    model_options: dict = option(
        default_factory=dict, cli=False, help="preset options (the CLI: --fusion, --head, ...)"
    )
    epochs: int = option(EPOCHS, check=at_least(1), help="epochs (the paper: 50 + 40 + 30)")
    milestones: tuple[int, ...] | None = option(
        None,
        parse=parse_ints,
        help="epochs at which lr drops 10x (default: 50/120 and 90/120 of --epochs)",
    )
    lr: float = option(LR, check=positive(), help="initial learning rate (Adam, betas 0.9/0.99)")
    lr_gamma: float = option(LR_GAMMA, cli=False, help="lr factor at each milestone")
    weight_decay: float = option(WEIGHT_DECAY, check=_NON_NEGATIVE, help="Adam weight decay")
    batch_size: int = option(
        BATCH_SIZE, check=at_least(1), help="global batch size, split across torchrun processes"
    )
    beta: float | str | None = option(
        None,
        parse=parse_beta,
        check=_BETA,
        help="orientation weight of the loss: a number, or 'paper' (the per-scene values derived "
        "from the paper's test results); default: from the training poses (docs/training.md)",
    )
    loss: str = option(
        "beta", choices=LOSSES, help="fixed-beta loss or learned homoscedastic weighting"
    )
    encoder_weights: str | None = option(
        "imagenet",
        help="imagenet (torchvision's cache, downloaded if missing; timm:NAME encoders: the "
        "Hugging Face or torch.hub cache only), none (random init), or a state-dict FILE",
    )
    crop_size: tuple[int, int] = option(
        (CROP_SIZE, CROP_SIZE),
        parse=parse_size,
        check=_SIZE,
        help="training/eval crop, N or HxW",
    )
    jitter: float | None = option(
        None, check=_NON_NEGATIVE, help="colour-jitter strength (default: off, as in the paper)"
    )
    novel_views: float = option(
        0.0,
        check=in_range(0, 1, "a fraction in [0, 1]"),
        help="fraction of every batch replaced by views warped from its RGB-D frames, with "
        "the moved camera's pose (0 = off; needs 'hgloc prepare --depth'; docs/training.md)",
    )
    view_shift: float = option(
        0.1,
        help="--novel-views: largest camera displacement in metres (with 5 deg: 88%% of a "
        "synthetic view valid on average, none below 50%%; docs/training.md)",
    )
    view_rot: float = option(5.0, help="--novel-views: largest camera rotation in degrees")
    view_min_valid: float = option(
        0.5,
        check=in_range(0, 1),
        help="--novel-views: a warped view with fewer valid pixels than this fraction is "
        "dropped and the original frame kept",
    )
    device: str = option("auto", choices=DEVICES, help="training device")
    precision: str = option(
        "auto",
        choices=PRECISIONS,
        help="auto = bf16 autocast on GPUs with native bf16, else fp32; tf32 = fp32 storage "
        "with TF32 tensor-core math (CUDA); the pose outputs and the loss are fp32 always",
    )
    workers: int = option(
        4,
        check=at_least(0, "0 (load in the main process) or more"),
        help="DataLoader worker processes",
    )
    in_memory: bool = option(False, help="load the shards into RAM")
    pose_source: str | None = option(
        None,
        help="the pose set to train and test against, one of the manifest's pose_sources "
        "(hgloc prepare --pose-source: original, dslam, sfm); default: its first",
    )
    seed: int = option(0, help="random seed")
    val: str = option(
        "none",
        help="validation frames held out of the training split, for best.pt: none, auto (one "
        "whole sequence if the scene has 3+, else the last 15%% of each), or seq-N[,seq-M]",
    )
    monitor_test: bool = option(
        False,
        help="also record test-split errors every --eval-every epochs (curves only: never "
        "used to choose anything)",
    )
    eval_every: int = option(
        10,
        check=at_least(0, "0 (only at the end) or more"),
        help="evaluate the --val frames (and with --monitor-test the test split) every N "
        "epochs and at the end; 0 = only at the end",
    )
    save_every_min: float = option(
        10.0,
        check=_NON_NEGATIVE,
        help="write the resumable last.pt at the end of the first epoch ending N minutes or "
        "more after the previous write (0 = every epoch), and always at the end of the run "
        "and when SIGTERM/SIGINT stops it (see docs/training.md)",
    )
    save_every: int = option(
        0,
        check=at_least(0, "0 or more"),
        help="also write last.pt every N epochs (0 = by --save-every-min only)",
    )
    compile: bool = option(
        False,
        help="torch.compile the model; off by default: every run compiles anew, which a small "
        "scene's few-minute run may not repay, and CPU needs a C++ compiler (docs/training.md)",
    )
    resume: bool = option(False, help="continue from OUT/last.pt")
    overwrite: bool = option(False, help="replace the run already in OUT (deletes its files)")
    progress: str = progress_option(no_progress=True)

    def __post_init__(self):
        """Normalise ``progress`` (hgloc 0.1's true/false are ``auto``/``off``); check ``beta``.

        Raises:
            ValueError: ``beta`` a string other than ``paper``, or an unknown ``progress``.
        """
        # A config.json of hgloc 0.1 holds progress true/false: the modes auto/off.
        object.__setattr__(self, "progress", as_mode(self.progress))
        if isinstance(self.beta, str) and self.beta != "paper":
            raise ValueError(f"beta must be a number, 'paper' or None, got {self.beta!r}")

    def check_options(self) -> None:
        """Check the settings that need no data, before anything is written (exit code 2).

        Each field's own rule (``option(check=...)``, its ``choices``) is checked by
        :func:`~hgloc.core.options.check_fields`; here only what involves several fields.

        Raises:
            ValueError: naming the flag: ``--epochs`` below 1, ``--lr`` not a positive
                number, ``--workers`` negative, ``--milestones`` not strictly increasing within
                1..epochs, ``--novel-views`` outside [0, 1], an unknown ``--model``,
                ``--encoder`` or model option, a ``--crop-size`` the model cannot take ...
        """
        check_fields(self)
        if self.resume and self.overwrite:
            raise ValueError(
                "--resume and --overwrite exclude each other: continue a run, or replace it"
            )
        parse_val(self.val)
        options = {"weights": self.encoder_weights, "input_size": tuple(self.crop_size)}
        resolve_options(self.model, {**options, **self.model_options})  # --model, --encoder, ...
        if self.milestones is not None:
            m = [int(v) for v in self.milestones]
            if any(b <= a for a, b in zip(m, m[1:])) or any(not 1 <= v <= self.epochs for v in m):
                raise ValueError(
                    f"--milestones {','.join(map(str, m))} must be strictly increasing epochs "
                    f"within 1..{self.epochs} (--epochs)"
                )

    def resolved_milestones(self) -> tuple[int, ...]:
        """Return the lr milestones: given, or the paper's 50 and 90 of 120 scaled to ``epochs``."""
        if self.milestones is not None:
            return tuple(int(m) for m in self.milestones)
        return lr_milestones(self.epochs)

    def beta_rule(self) -> str:
        """Return the :data:`BETA_SOURCES` entry that gives this run's beta."""
        if self.beta is None:
            return "training poses"
        return PAPER_BETA_SOURCE if self.beta == "paper" else "given"

    def resolved_beta(self, manifest: Mapping | None = None) -> float:
        """Return the loss's beta, by the rule of :meth:`beta_rule`.

        A given number; ``paper``: the scene's :data:`hgloc.paper.PAPER_TEST_BETA`; default:
        the training poses' (``manifest``'s ``default_beta``, written by ``hgloc prepare``;
        without it :data:`~hgloc.data.prepare.stats.FALLBACK_BETA`).

        Args:
            manifest: the scene's manifest, read for ``default_beta`` by the default rule
                only; None: :data:`~hgloc.data.prepare.stats.FALLBACK_BETA` then.

        Raises:
            HglocError: ``paper`` for a scene the paper has no value for.
        """
        if self.beta == "paper":
            beta = paper_test_beta(self.scene)
            if beta is None:
                raise HglocError(
                    f"--beta paper: the paper's values are for the 7-Scenes scenes "
                    f"({', '.join(PAPER_TEST_BETA)}), not {self.scene!r}"
                )
            return beta
        if self.beta is not None:
            return float(self.beta)
        return float((manifest or {}).get("default_beta", FALLBACK_BETA))
