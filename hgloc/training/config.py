"""``TrainConfig``: every setting of a training run, ``hgloc train``'s options, ``RUN/config.json``."""

from __future__ import annotations

from dataclasses import dataclass

from hgloc.devices import DEVICES
from hgloc.losses import LOSSES
from hgloc.options import option, parse_ints, parse_size
from hgloc.paper import (
    BATCH_SIZE,
    CROP_SIZE,
    EPOCHS,
    LR,
    LR_GAMMA,
    WEIGHT_DECAY,
    default_beta,
    lr_milestones,
)
from hgloc.progress import as_mode, progress_option
from hgloc.training.precision import PRECISIONS

__all__ = ["TrainConfig"]


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs; saved as ``RUN/config.json``; ``hgloc train``'s options.

    Defaults are the paper's: Adam (0.9, 0.99), weight decay 1e-5, batch 40, lr 1e-3 for
    50 epochs, 1e-4 for 40 and 1e-5 for 30 (milestones at 50/120 and 90/120 of ``epochs``
    unless given), dropout 0.5, random 224x224 crops. ``val`` holds frames out of the
    training split (``none``, ``auto``, ``seq-N[,seq-M]``, see :mod:`hgloc.data.splits`);
    ``monitor_test`` records test-split errors every ``eval_every`` epochs, for curves only.
    Each field's help text is its ``--help`` line (:mod:`hgloc.options`).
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
    epochs: int = option(EPOCHS, help="epochs (the paper: 50 + 40 + 30)")
    milestones: tuple[int, ...] | None = option(
        None,
        parse=parse_ints,
        help="epochs at which lr drops 10x (default: 50/120 and 90/120 of --epochs)",
    )
    lr: float = option(LR, help="initial learning rate (Adam, betas 0.9/0.99)")
    lr_gamma: float = option(LR_GAMMA, cli=False, help="lr factor at each milestone")
    weight_decay: float = option(WEIGHT_DECAY, help="Adam weight decay")
    batch_size: int = option(BATCH_SIZE, help="global batch size, split across torchrun processes")
    beta: float | None = option(
        None, help="orientation weight of the loss (default: per scene, see docs/training.md)"
    )
    loss: str = option(
        "beta", choices=LOSSES, help="fixed-beta loss or learned homoscedastic weighting"
    )
    encoder_weights: str | None = option(
        "imagenet", help="imagenet (torchvision cache), none (random init), or a state-dict FILE"
    )
    crop_size: tuple[int, int] = option(
        (CROP_SIZE, CROP_SIZE), parse=parse_size, help="training/eval crop, N or HxW"
    )
    jitter: float | None = option(
        None, help="colour-jitter strength (default: off, as in the paper)"
    )
    device: str = option("auto", choices=DEVICES, help="training device")
    precision: str = option(
        "auto",
        choices=PRECISIONS,
        help="auto = bf16 autocast on GPUs with native bf16, else fp32; tf32 = fp32 storage "
        "with TF32 tensor-core math (CUDA); the pose outputs and the loss are fp32 always",
    )
    workers: int = option(4, help="DataLoader worker processes")
    in_memory: bool = option(False, help="load the shards into RAM")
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
        help="evaluate the --val frames (and with --monitor-test the test split) every N "
        "epochs and at the end; 0 = only at the end",
    )
    save_every_min: float = option(
        10.0,
        help="write the resumable last.pt at the end of the first epoch ending N minutes or "
        "more after the previous write (0 = every epoch), and always at the end of the run "
        "and when SIGTERM/SIGINT stops it (see docs/training.md)",
    )
    save_every: int = option(
        0, help="also write last.pt every N epochs (0 = by --save-every-min only)"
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
        # A config.json of hgloc 0.1 holds progress true/false: the modes auto/off.
        object.__setattr__(self, "progress", as_mode(self.progress))

    def resolved_milestones(self) -> tuple[int, ...]:
        """Return the lr milestones: given ones, or the paper's 50/90 of 120 scaled to ``epochs``."""
        if self.milestones is not None:
            return tuple(int(m) for m in self.milestones)
        return lr_milestones(self.epochs)

    def resolved_beta(self) -> float:
        return float(self.beta) if self.beta is not None else default_beta(self.scene)
