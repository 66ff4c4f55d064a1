"""The run folder: what a run writes there, the refusal to clobber one, and its per-epoch records.

``metrics.jsonl`` (one JSON record per epoch), TensorBoard scalars (optional) and the
one-line epoch summary printed to the terminal.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from hgloc.core.errors import HglocError
from hgloc.metrics import format_result

__all__ = [
    "END_OF_SCHEDULE",
    "RUN_FILES",
    "check_out",
    "epoch_line",
    "log_scalars",
    "read_metrics",
    "remove_run",
    "tensorboard",
]

#: What a run writes into its folder; a folder holding any of them is a run that only
#: ``--resume`` continues and only ``--overwrite`` replaces.
RUN_FILES = ("config.json", "metrics.jsonl", "last.pt", "final.pt", "best.pt", "tb")

#: ``selected_on`` of ``last.pt`` and ``final.pt``.
END_OF_SCHEDULE = "end of schedule"


def check_out(out: Path, config) -> None:
    """Refuse an output folder that cannot be one, or that holds a run we were not told to touch.

    Args:
        out: the run folder (``--out``); it may not exist yet.
        config: the run's configuration: with ``resume`` an existing folder is continued,
            with ``overwrite`` its run is replaced.

    Raises:
        HglocError: ``out`` or the nearest existing parent is not a folder, or ``out``
            holds a run's files (:data:`RUN_FILES`) without ``--resume`` or ``--overwrite``.
    """
    if out.exists() and not out.is_dir():
        raise HglocError(f"--out {out}: exists and is not a folder")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise HglocError(f"--out {out}: {parent} is a file, not a folder")
    if out.is_dir() and config.resume:
        return
    existing = [n for n in RUN_FILES if (out / n).exists()]
    if existing and not config.overwrite:
        raise HglocError(
            f"--out {out} already holds a run ({', '.join(existing)}): pass --resume to "
            "continue it or --overwrite to replace it"
        )


def remove_run(out: Path) -> None:
    """Delete a run's files (:data:`RUN_FILES`) from its folder, and nothing else.

    Args:
        out: the run folder.
    """
    for name in RUN_FILES:
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def log_scalars(writer, record: dict, epoch: int) -> None:
    """Write an epoch record's numbers as TensorBoard scalars (``val/...``, ``test/...``).

    Args:
        writer: the TensorBoard ``SummaryWriter`` (:func:`tensorboard`).
        record: the epoch's ``metrics.jsonl`` record.
        epoch: the epoch (1-based), the scalars' step.
    """
    scalars = {k: v for k, v in record.items() if isinstance(v, (int, float))}
    for split in ("val", "test"):
        scalars.update({f"{split}/{k}": v for k, v in record.get(split, {}).items()})
    for k, v in scalars.items():
        writer.add_scalar(k, v, epoch)


def tensorboard(out: Path):
    """Return a TensorBoard writer of ``out/tb``, or None when TensorBoard is not installed.

    Args:
        out: the run folder.
    """
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # tensorboard is optional
        return None
    return SummaryWriter(str(out / "tb"))


def read_metrics(path: Path, upto_epoch: int) -> list[str]:
    """Return the lines of ``metrics.jsonl`` up to an epoch (what a resumed run keeps).

    Lines that do not parse (one half-written when a run was killed) are left out.

    Args:
        path: the ``metrics.jsonl`` file; a missing one has no lines.
        upto_epoch: the last epoch kept (the epochs ``last.pt`` holds).
    """
    if not path.exists():
        return []
    kept = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["epoch"] <= upto_epoch:
                kept.append(line)
        except (ValueError, KeyError, TypeError):
            continue  # a line half-written when the run was killed
    return kept


def epoch_line(record: dict, epochs: int) -> str:
    """Return the one-line summary of an epoch printed to the terminal.

    Args:
        record: the epoch's ``metrics.jsonl`` record (with ``val``/``test`` when evaluated).
        epochs: the number of epochs of the schedule.
    """
    line = (
        f"epoch {record['epoch']}/{epochs}  loss {record['loss']:.4f} "
        f"(t {record['loss_t']:.4f}, q {record['loss_q']:.4f})  lr {record['lr']:.0e}  "
        f"{record['images_per_s']:.0f} img/s"
    )
    if "val" in record:
        v = record["val"]
        line += f"  val {format_result(v['median_translation_m'], v['median_rotation_deg'])}"
        line += f" (score {v['score']:.3f})"
    if "test" in record:
        v = record["test"]
        line += f"  test {format_result(v['median_translation_m'], v['median_rotation_deg'])}"
    return line
