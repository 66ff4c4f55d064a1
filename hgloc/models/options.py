"""Command-line overrides of a preset's model options (``hgloc train --fusion sum ...``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from hgloc.core.options import option, parse_ints
from hgloc.models.decoder import FUSIONS
from hgloc.models.heads import HEADS

__all__ = ["ModelOverrides"]


@dataclass(frozen=True)
class ModelOverrides:
    """Options that replace a preset's defaults; None keeps the preset's value."""

    encoder: str | None = option(
        None,
        help="override the preset's encoder (resnet34): resnet18, resnet50, any registered "
        "encoder, or timm:NAME with the timm extra ('hgloc models' lists them)",
    )
    fusion: str | None = option(None, choices=FUSIONS, help="override the preset's skip fusion")
    head: str | None = option(None, choices=HEADS, help="override the preset's head")
    spp_levels: tuple[int, ...] | None = option(
        None, parse=parse_ints, help="SPP pyramid levels, e.g. 1,2,4"
    )
    hidden: int | None = option(None, help="width of the regressor's FC layer (the paper: 2048)")
    dropout: float | None = option(None, help="regressor dropout (the paper: 0.5)")

    def as_options(self) -> dict:
        """Return the overrides that are set, as ``build_model`` keyword options."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}
