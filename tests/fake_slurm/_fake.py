"""A fake Slurm for tests: sbatch, srun, squeue, sacct, scancel, scontrol on PATH.

Each command records its arguments in ``$FAKE_SLURM_DIR/calls.jsonl``. ``sbatch`` keeps a
copy of the script, refuses a partition not in ``$FAKE_SLURM_PARTITIONS`` (default
``gpu,cpu``) as Slurm does, and starts a detached runner that runs each array task's batch
script one after the other as a local process with Slurm's environment (SLURM_JOB_ID,
SLURM_ARRAY_JOB_ID, SLURM_ARRAY_TASK_ID, SLURM_NTASKS, ...); ``srun`` starts the job's tasks
(SLURM_PROCID, SLURM_LOCALID) with their output files. Task states live in
``$FAKE_SLURM_DIR/state/<job>_<task>`` for ``sacct`` and ``squeue``; ``scontrol requeue``
runs a task once more when it ends.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(os.environ["FAKE_SLURM_DIR"])
STATE = ROOT / "state"


def record(name: str, argv: list[str]) -> None:
    ROOT.mkdir(parents=True, exist_ok=True)
    with open(ROOT / "calls.jsonl", "a") as fh:
        fh.write(json.dumps({"cmd": name, "argv": argv}) + "\n")


def set_state(key: str, state: str) -> None:
    STATE.mkdir(parents=True, exist_ok=True)
    (STATE / f"{key}.tmp").write_text(state)
    (STATE / f"{key}.tmp").rename(STATE / key)


def options(script: str) -> dict[str, str]:
    found = {}
    for line in script.splitlines():
        m = re.match(r"#SBATCH --([\w-]+)(?:=(.*))?$", line.strip())
        if m:
            found[m.group(1)] = (m.group(2) or "").strip("'\"")
    return found


def fill(pattern: str, array: str, task: str, job: str, rank: str = "0") -> str:
    return pattern.replace("%A", array).replace("%a", task).replace("%j", job).replace("%t", rank)


def sbatch(argv: list[str]) -> int:
    record("sbatch", argv)
    path = Path(argv[-1])
    script = path.read_text()
    opts = options(script)
    allowed = os.environ.get("FAKE_SLURM_PARTITIONS", "gpu,cpu").split(",")
    if opts.get("partition") and opts["partition"] not in allowed:
        print("sbatch: error: invalid partition specified: " + opts["partition"], file=sys.stderr)
        print(
            "sbatch: error: Batch job submission failed: Invalid partition name specified",
            file=sys.stderr,
        )
        return 1
    counter = ROOT / "next_id"
    job = int(counter.read_text()) if counter.exists() else 1000
    first, _, last = opts.get("array", "0").split("%")[0].partition("-")
    tasks = list(range(int(first), int(last or first) + 1))
    counter.write_text(str(job + 1 + len(tasks)))  # array tasks have job ids of their own
    (ROOT / f"script-{job}.sh").write_text(script)
    keys = [f"{job}_{t}" if "array" in opts else str(job) for t in tasks]
    for key in keys:
        set_state(key, "PENDING")
    subprocess.Popen(
        [sys.executable, __file__, "_run", str(job), *keys],
        start_new_session=True,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    print(f"Submitted batch job {job}")
    return 0


def run_tasks(job: str, keys: list[str]) -> None:
    script = ROOT / f"script-{job}.sh"
    opts = options(script.read_text())
    ntasks = int(opts.get("ntasks-per-node") or 1) * int(opts.get("nodes") or 1)
    for key in keys:
        task = key.partition("_")[2]
        while True:
            set_state(key, "RUNNING")
            own = str(int(job) + 1 + int(task)) if task else job
            env = {
                **os.environ,
                "SLURM_JOB_ID": own,
                "SLURM_NTASKS": str(ntasks),
                "SLURM_JOB_NUM_NODES": "1",
                "SLURM_NODEID": "0",
                "SLURM_JOB_NODELIST": "localhost",
                "SLURM_SUBMIT_DIR": os.getcwd(),
                "FAKE_SLURM_ARRAY": job,
                "FAKE_SLURM_TASK": task,
            }
            if task:
                env.update(SLURM_ARRAY_JOB_ID=job, SLURM_ARRAY_TASK_ID=task)
            out = fill(opts.get("output", os.devnull), job, task, env["SLURM_JOB_ID"])
            with open(out, "a") as fh:
                rc = subprocess.call(["bash", str(script)], env=env, stdout=fh, stderr=fh)
            flag = STATE / f"{key}.requeue"
            if flag.exists():
                flag.unlink()
                continue
            set_state(key, "COMPLETED" if rc == 0 else "FAILED")
            break


def srun(argv: list[str]) -> int:
    record("srun", argv)
    files, rest = {}, list(argv)
    while rest and rest[0].startswith("--"):
        flag = rest.pop(0)
        if flag in ("--output", "--error"):
            files[flag] = rest.pop(0)
    job = os.environ.get("FAKE_SLURM_ARRAY", os.environ.get("SLURM_JOB_ID", "0"))
    task = os.environ.get("FAKE_SLURM_TASK", "")
    procs = []
    for rank in range(int(os.environ.get("SLURM_NTASKS", "1"))):
        env = {**os.environ, "SLURM_PROCID": str(rank), "SLURM_LOCALID": str(rank)}
        out = open(fill(files.get("--output", os.devnull), job, task, job, str(rank)), "a")
        err = open(fill(files.get("--error", os.devnull), job, task, job, str(rank)), "a")
        procs.append(subprocess.Popen(rest, env=env, stdout=out, stderr=err))
    return max(abs(p.wait()) for p in procs)


def states(ids: list[str]) -> list[tuple[str, str]]:
    arrays = {i.split("_")[0] for i in ids}
    got = []
    for path in sorted(STATE.glob("*")) if STATE.exists() else []:
        if "." not in path.name and path.name.split("_")[0] in arrays:
            got.append((path.name, path.read_text()))
    return got


def sacct(argv: list[str]) -> int:
    record("sacct", argv)
    ids = [argv[i + 1] for i, a in enumerate(argv) if a == "-j"]
    print("JobID|State|NodeList")
    for key, state in states(ids):
        print(f"{key}|{state}|localhost")
    return 0


def squeue(argv: list[str]) -> int:
    record("squeue", argv)
    ids = argv[argv.index("-j") + 1].split(",") if "-j" in argv else []
    for key, state in states(ids):
        if state in ("PENDING", "RUNNING"):
            print(f"{key}|{state}")
    return 0


def scancel(argv: list[str]) -> int:
    record("scancel", argv)
    for key, state in states([a for a in argv if not a.startswith("-")]):
        if state == "PENDING":
            set_state(key, "CANCELLED")
    return 0


def scontrol(argv: list[str]) -> int:
    record("scontrol", argv)
    if argv[:1] == ["requeue"]:
        for key in argv[1].split(","):
            STATE.mkdir(parents=True, exist_ok=True)
            (STATE / f"{key}.requeue").touch()
    return 0


if __name__ == "__main__":
    if sys.argv[1] == "_run":
        run_tasks(sys.argv[2], sys.argv[3:])
        sys.exit(0)
    command = {
        "sbatch": sbatch,
        "srun": srun,
        "sacct": sacct,
        "squeue": squeue,
        "scancel": scancel,
        "scontrol": scontrol,
    }[sys.argv[1]]
    sys.exit(command(sys.argv[2:]))
