"""The ``slurm`` launcher: a recipe's runs as one Slurm job array, through submitit.

``OUT/slurm/`` is submitit's folder: the pickled tasks, their logs
(``<array>_<task>_0_log.out`` / ``.err``: ``%A_%a``, then the rank) and ``jobs.json``, the
record of which array task trains which run. A run is submitted when it has no
``eval/summary.json`` (``final.pt`` for training-only runs) and no task of it is queued or
running (``sacct``); so rerunning the recipe submits only what is missing or failed.
``--collect`` submits nothing and lists what is not finished; ``--dry-run`` prints the
sbatch script and the runs; ``--wait`` waits for the array. Each task is
:class:`hgloc.experiments.slurm_task.RunTask` (docs/cluster.md: preemption and requeue).
"""

from __future__ import annotations

import json
import os
import pickle
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from hgloc.core.atomic import atomic_write
from hgloc.core.errors import HglocError
from hgloc.experiments.runs import RunsPending
from hgloc.experiments.slurm_task import RunTask

__all__ = [
    "ACTIVE",
    "JOBS_FILE",
    "check_recipe_folder",
    "launch_slurm",
    "sbatch_parameters",
    "sbatch_script",
]

#: The record of the submitted array tasks, under ``OUT/slurm/``.
JOBS_FILE = "jobs.json"
#: Slurm states of a task that is still going to run: not resubmitted.
ACTIVE = (
    "PENDING",
    "RUNNING",
    "REQUEUED",
    "CONFIGURING",
    "COMPLETING",
    "RESIZING",
    "SUSPENDED",
    "REQUEUE_HOLD",
    "REQUEUE_FED",
    "SIGNALING",
    "STAGE_OUT",
)
#: Requeues after a time-out before a task is given up (preemptions do not count).
MAX_TIMEOUTS = 20
#: Seconds between two ``sacct`` calls with ``--wait`` (``HGLOC_SLURM_POLL_S`` sets it).
POLL_S = 30.0


def _submitit():
    try:
        import submitit
    except ImportError:
        raise HglocError(
            "--launcher slurm needs submitit, which is not installed: pip install "
            "'hgloc[cluster]' (or pip install 'submitit>=1.5')"
        ) from None
    return submitit


def sbatch_parameters(options, tasks: int, job_name: str) -> dict:
    """Return the sbatch settings of the array, as submitit's ``SlurmExecutor`` names them.

    One node per run, one task and one GPU per rank; unset options (None) are left to the
    cluster's defaults.

    Args:
        options: the ``--slurm-*`` options (:class:`~hgloc.experiments.launch.LaunchOptions`).
        tasks: the array's tasks (runs), which bound its parallelism.
        job_name: the Slurm job name (``hgloc-<recipe>``).
    """
    gpus = options.slurm_gpus_per_run
    extra = dict(pair.split("=", 1) for pair in options.slurm_extra)
    params = {
        "job_name": job_name,
        "partition": options.slurm_partition,
        "time": options.slurm_time,
        "nodes": 1,
        "ntasks_per_node": gpus,
        "gpus_per_node": gpus,
        "cpus_per_task": options.slurm_cpus_per_gpu,
        "account": options.slurm_account,
        "qos": options.slurm_qos,
        "constraint": options.slurm_constraint,
        "signal_delay_s": 120,
        "array_parallelism": min(tasks, options.slurm_array_parallelism),
        "additional_parameters": extra,
    }
    if options.slurm_mem is not None:
        params["mem_gb"] = options.slurm_mem
    return {k: v for k, v in params.items() if v is not None}


def sbatch_script(params: dict, folder: Path, tasks: int) -> str:
    """Return the sbatch script submitit writes for the array of ``tasks`` tasks (``--dry-run``).

    submitit has no public call for an array's script; ``_make_sbatch_string`` is the function
    its ``SlurmExecutor`` writes it with (submitit 1.5).

    Args:
        params: :func:`sbatch_parameters`'s settings.
        folder: submitit's folder (``OUT/slurm``).
        tasks: the array's tasks (1: a plain job, no array).
    """
    from submitit.slurm.slurm import _convert_mem, _make_sbatch_string

    sbatch = {k: v for k, v in params.items() if k != "mem_gb"}
    if "mem_gb" in params:
        sbatch["mem"] = _convert_mem(params["mem_gb"])
    command = (
        f"{shlex.quote(sys.executable)} -u -m submitit.core._submit {shlex.quote(str(folder))}"
    )
    array = tasks if tasks > 1 else None  # one run is a plain job, as submitit submits it
    return _make_sbatch_string(command=command, folder=folder, map_count=array, **sbatch)


def check_recipe_folder(out: Path, recipe: str) -> None:
    """Refuse ``--collect`` on a folder no run of ``recipe`` wrote (nothing is written there).

    Args:
        out: the recipe's ``--out`` folder.
        recipe: the recipe's name.

    Raises:
        HglocError: neither ``OUT/slurm/jobs.json`` of ``recipe`` nor ``OUT/<recipe>.md``.
    """
    jobs = out / "slurm" / JOBS_FILE
    if jobs.is_file():
        try:
            owner = json.loads(jobs.read_text()).get("recipe")
        except (json.JSONDecodeError, AttributeError):
            raise HglocError(f"--collect: {jobs} is not a jobs record (not JSON)") from None
        if owner != recipe:
            raise HglocError(f"--collect: {out} holds the runs of recipe {owner!r}, not {recipe!r}")
        return
    if not (out / f"{recipe}.md").is_file():
        raise HglocError(
            f"--collect: {out} is not the output folder of recipe {recipe!r} (no "
            f"slurm/{JOBS_FILE}, no {recipe}.md): give the --out it was submitted with"
        )


def _read_jobs(folder: Path, recipe: str) -> dict:
    path = folder / JOBS_FILE
    if not path.exists():
        return {"recipe": recipe, "arrays": [], "runs": {}}
    return json.loads(path.read_text())


def _write_jobs(folder: Path, record: dict) -> None:
    text = json.dumps(record, indent=2) + "\n"
    atomic_write(folder / JOBS_FILE, lambda p: p.write_text(text))


def _states(job_ids: Sequence[str]) -> dict[str, str]:
    """Return the Slurm state of each array task ``<array>_<task>`` (``sacct``); unknown: absent."""
    arrays = sorted({j.split("_")[0] for j in job_ids})
    if not arrays or shutil.which("sacct") is None:
        return {}
    from submitit.slurm.slurm import SlurmInfoWatcher

    cmd = ["sacct", "-o", "JobID,State,NodeList", "--parsable2"]
    for a in arrays:
        cmd += ["-j", a]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        return {}
    info = SlurmInfoWatcher().read_info(proc.stdout)
    return {j: info[j]["State"].split()[0] for j in job_ids if j in info}


def _log(folder: Path, job_id: str) -> Path:
    return folder / f"{job_id}_0_log.err"


def _task_error(folder: Path, job_id: str) -> str | None:
    """The last line of a task's error, from submitit's result file (None: no error there)."""
    path = folder / f"{job_id}_0_result.pkl"
    try:
        with open(path, "rb") as fh:
            outcome, value = pickle.load(fh)  # the task's own file: ("error", traceback)
    except (OSError, ValueError, pickle.UnpicklingError, EOFError, TypeError):
        return None
    lines = [line for line in str(value).splitlines() if line.strip()]
    return lines[-1].strip() if outcome == "error" and lines else None


def _status(run, entry: dict | None, states: dict, folder: Path) -> str:
    if entry is None:
        return "not submitted"
    job = entry["job_id"]
    state, error = states.get(job, "UNKNOWN"), _task_error(folder, job)
    if state in ACTIVE and error is None:
        return f"{state.lower()} (job {job})"
    why = "error" if state in ACTIVE else state
    return f"failed: {why} (job {job}; log {_log(folder, job)})" + (f": {error}" if error else "")


def _squeue(job_ids: Sequence[str]) -> dict[str, str]:
    """The states ``squeue`` knows (a task ``sacct`` does not list yet, just submitted)."""
    arrays = sorted({j.split("_")[0] for j in job_ids})
    if not arrays or shutil.which("squeue") is None:
        return {}
    from submitit.slurm.slurm import read_job_id

    proc = subprocess.run(
        ["squeue", "-h", "-o", "%i|%T", "-j", ",".join(arrays)], capture_output=True, text=True
    )
    got = {}
    for line in proc.stdout.splitlines() if proc.returncode == 0 else []:
        jid, _, state = line.strip().partition("|")
        for parts in read_job_id(jid) if jid else []:
            last = int(parts[2]) if len(parts) > 2 else int(parts[1]) if len(parts) > 1 else None
            tasks = [] if last is None else range(int(parts[1]), last + 1)
            for key in [f"{parts[0]}_{t}" for t in tasks] or [parts[0]]:
                got[key] = state.strip()
    return got


def _all_states(job_ids: Sequence[str]) -> dict[str, str]:
    states = _states(job_ids)
    missing = [j for j in job_ids if j not in states]
    return {**_squeue(missing), **states} if missing else states


def _listing(runs, entries: dict, states: dict, folder: Path) -> tuple[list[str], bool]:
    lines = [f"  {r.name}: {_status(r, entries.get(str(r.folder)), states, folder)}" for r in runs]
    return lines, any(": failed: " in line for line in lines)


def _submit(options, todo, folder: Path, record: dict, params: dict) -> list[str]:
    """Submit ``todo`` as one array; record its tasks in ``jobs.json``; return the job ids."""
    submitit = _submitit()
    missing = [c for c in ("sbatch", "srun") if shutil.which(c) is None]
    if missing:
        raise HglocError(
            f"--launcher slurm: {', '.join(missing)} not found on PATH: submit "
            "from a Slurm login node (--dry-run prints the script anywhere)"
        )
    folder.mkdir(parents=True, exist_ok=True)
    before = set(folder.iterdir())
    executor = submitit.SlurmExecutor(folder=folder, max_num_timeout=MAX_TIMEOUTS)
    try:
        executor.update_parameters(**params)
        jobs = executor.submit_array([RunTask(r) for r in todo])
    except Exception as err:  # sbatch's refusal (a partition, an account...), or a bad option
        for path in set(folder.iterdir()) - before:  # the pickles of what was not submitted
            path.unlink(missing_ok=True) if path.is_file() else shutil.rmtree(path, True)
        why = " ".join(str(err).split())[-600:]
        raise HglocError(
            f"sbatch refused the job array of {len(todo)} task(s) (partition "
            f"{options.slurm_partition or 'default'}): {why}; nothing was "
            "submitted"
        ) from None
    ids = [job.job_id for job in jobs]
    record["arrays"].append(
        {
            "array": ids[0].split("_")[0],
            "tasks": len(ids),
            "submitted": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "argv": sys.argv,
        }
    )
    for run, jid in zip(todo, ids):
        record["runs"][str(run.folder)] = {"name": run.name, "job_id": jid}
    _write_jobs(folder, record)
    return ids


def _wait(runs, record: dict, folder: Path) -> dict[Path, dict]:
    """``--wait``: poll until no task of ``runs`` is active; return the finished runs' results.

    Raises:
        HglocError: a run did not finish; each is listed with its state and log.
    """
    ids = [record["runs"][str(r.folder)]["job_id"] for r in runs]
    poll = float(os.environ.get("HGLOC_SLURM_POLL_S", POLL_S))
    print(f"waiting for {len(ids)} task(s) (sacct every {poll:g} s)", flush=True)
    while True:
        states = _all_states(ids)
        ended = [
            (folder / f"{j}_0_result.pkl").exists() or states.get(j, "PENDING") not in ACTIVE
            for j in ids
        ]
        if all(ended):
            break
        time.sleep(poll)
    left = [r for r in runs if not r.done()]
    if left:
        lines, _ = _listing(left, record["runs"], _all_states(ids), folder)
        raise HglocError(f"{len(left)} run(s) did not finish:\n" + "\n".join(lines))
    return {r.folder: _result(r) for r in runs}


def _result(run) -> dict:
    return json.loads((run.folder / "eval" / "summary.json").read_text()) if run.evaluate else {}


def launch_slurm(options, runs, out: Path, recipe: str) -> dict[Path, dict]:
    """The ``slurm`` launcher: submit the unfinished ``runs`` as one Slurm job array.

    :func:`hgloc.experiments.launch.launch` calls it; a run a task of which is queued or
    running is not submitted again.

    Args:
        options: the launcher's options (``--slurm-*``, ``dry_run``, ``wait``, ``collect``).
        runs: the unfinished runs.
        out: the recipe's output folder (submitit's folder is ``OUT/slurm``).
        recipe: the recipe's name (``train`` for ``hgloc train --launcher slurm``).

    Returns:
        With ``--wait``, ``{run folder: summary}`` once every run finished; ``{}`` for no runs.

    Raises:
        RunsPending: submitted (or ``--collect``/``--dry-run``, or still running): the message
            lists the runs; with ``--wait`` only when some failed.
        HglocError: submitit missing, sbatch's refusal (nothing submitted).
    """
    folder = out / "slurm"
    record = _read_jobs(folder, recipe)
    if not runs:
        return {}
    entries = {str(r.folder): record["runs"].get(str(r.folder)) for r in runs}
    states = _all_states([e["job_id"] for e in entries.values() if e])
    if getattr(options, "collect", False):
        lines, failed = _listing(runs, record["runs"], states, folder)
        raise RunsPending(f"{len(runs)} run(s) not finished:\n" + "\n".join(lines), failed=failed)
    _submitit()
    busy = {k for k, e in entries.items() if e and states.get(e["job_id"]) in ACTIVE}
    todo = [r for r in runs if str(r.folder) not in busy]
    params = sbatch_parameters(options, len(todo), f"hgloc-{recipe}")
    if options.dry_run:
        raise RunsPending(_dry_run(params, folder, todo, runs, busy))
    ids = _submit(options, todo, folder, record, params) if todo else []
    if options.wait:
        return _wait(runs, record, folder)
    return_hint = (
        f"its folder: {runs[0].folder} (sacct -j {ids[0].split('_')[0]})"
        if recipe == "train" and ids
        else "collect the table when they are done:\n  "
        + shlex.join([sys.executable, *sys.argv, "--collect"])
    )
    lines, _ = _listing(runs, record["runs"], {**states, **dict.fromkeys(ids, "PENDING")}, folder)
    array = f"job array {ids[0].split('_')[0]} ({len(ids)} task(s))" if ids else "nothing"
    raise RunsPending(
        f"submitted {array}; record: {folder / JOBS_FILE}; logs: {folder}/<job>_0_log.out|err\n"
        + "\n".join(lines)
        + f"\n{return_hint}"
    )


def _dry_run(params: dict, folder: Path, todo, runs, busy) -> str:
    head = f"--dry-run: nothing submitted. The sbatch script of the array ({len(todo)} task(s)):"
    script = sbatch_script(params, folder, len(todo)) if todo else "(nothing to submit)"
    rows = [f"  {k:>4}  {r.name}  {r.folder}" for k, r in enumerate(todo)]
    rows += [
        f"     -  {r.name}  (queued or running: not submitted again)"
        for r in runs
        if str(r.folder) in busy
    ]
    return "\n".join([head, "", script.rstrip("\n"), "", "array task  run  folder", *rows])
