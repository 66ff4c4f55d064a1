"""Reproduce the paper's Table 1: Hourglass-Pose and HourglassSum-Pose on every scene.

Writes OUT/table1.md (the paper's columns beside the measured ones, their ratio, and the
average row) and OUT/table1.png. Every run trains on the whole training split and is reported
at the end of its schedule (final.pt) on the test split: nothing is selected on test. The
precision defaults to tf32 (fp32 storage, TF32 tensor-core math on CUDA; fp32 on CPU).
Finished (variant, scene) runs are skipped, so rerunning resumes.
Example (GPU): python recipes/table1.py --data cache/7scenes --out cache/runs/table1
"""

from __future__ import annotations

from hgloc.experiments.recipe import protocol_note, run_recipe
from hgloc.experiments.variants import Variant
from hgloc.metrics import format_result
from hgloc.paper import paper_result

VARIANTS = [
    Variant("hourglass-pose", "hourglass-pose"),
    Variant("hourglasssum-pose", "hourglasssum-pose"),
]


def table1(summaries: list[dict]) -> str:
    """Return the markdown of Table 1: paper vs measured medians per scene, plus averages."""
    scenes = list(dict.fromkeys(s["scene"] for s in summaries))
    by = {(s["scene"], s["variant"]): s for s in summaries}
    head = "| scene |" + "".join(
        f" {v.label} (paper) | {v.label} (measured) | ratio |" for v in VARIANTS
    )
    lines = [head, "| --- |" + " --- | --- | --- |" * len(VARIANTS)]
    sums = {v.label: [[], [], [], []] for v in VARIANTS}
    for scene in scenes + ["average"]:
        row = f"| {scene} |"
        for v in VARIANTS:
            acc = sums[v.label]
            if scene == "average":
                paper = paper_result("average", v.model) if len(scenes) == 7 else None
                got = (sum(acc[0]) / len(acc[0]), sum(acc[1]) / len(acc[1])) if acc[0] else None
            else:
                paper = paper_result(scene, v.model)
                s = by.get((scene, v.label))
                got = (s["median_translation_m"], s["median_rotation_deg"]) if s else None
                if got:
                    acc[0].append(got[0])
                    acc[1].append(got[1])
            ratio = f"{got[0] / paper[0]:.2f}x, {got[1] / paper[1]:.2f}x" if paper and got else "—"
            row += f" {format_result(*paper) if paper else '—'} | {format_result(*got) if got else '—'} | {ratio} |"
        lines.append(row)
    note = (
        ""
        if len(scenes) == 7
        else "\nThe paper's average row needs all seven scenes; the average here is over the scenes run.\n"
    )
    protocol = "\n" + protocol_note(summaries) + "\n"
    return (
        "# Table 1: median translation and rotation errors\n\n"
        + "\n".join(lines)
        + "\n"
        + note
        + protocol
    )


if __name__ == "__main__":
    run_recipe(
        __doc__,
        "table1",
        "Table 1: Hourglass-Pose vs HourglassSum-Pose",
        lambda config: VARIANTS,
        markdown=table1,
        precision="tf32",
    )
