"""Tests for the cluster path of ``python -m afor_trl.train -m``: Hydra's submitit launcher.

``hydra/launcher=local`` (conf/hydra/launcher/local.yaml, submitit's local executor) pickles
each job and runs it under a controller process as Slurm would (slurm.yaml), and requeues a job
on submitit's timeout/preemption signal, SIGUSR2, the signal slurm.yaml's sbatch script asks
Slurm to send 120 s before the time limit. A sweep of two seeds runs through it; one job is
sent SIGUSR2 mid-run, is requeued, and continues its run directory's checkpoint (resume=auto).
slurm.yaml's sbatch script is built by the plugin without a cluster."""

from __future__ import annotations

import os
import pickle
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.utils import JobStatus
from hydra.utils import instantiate
from omegaconf import OmegaConf
from test_train import SMOKE, read_metrics

from afor_trl.config import config_dir

pytest.importorskip("hydra_plugins.hydra_submitit_launcher")  # pip install hydra-submitit-launcher
submitit = pytest.importorskip("submitit")

REPO = Path(__file__).resolve().parent.parent
ITERATIONS = 3  # of 400 frames: the signal comes after the first one's checkpoint
OVERRIDES = [
    *SMOKE,
    f"train.total_frames={400 * ITERATIONS}",
    "train.eval_every=0",  # one evaluation, after the last iteration: best_checkpoint.pt
    "train.test_episodes=0",
]


@dataclass
class Sweep:
    """A finished ``-m seed=0,1`` sweep through the local launcher, job 1 requeued once."""

    returncode: int
    output: str  # the launching process's stdout and stderr
    jobs: list[Path]  # the run directories, job 0 first
    logs: dict[Path, str]  # each run directory's submitit logs (.submitit/<job id>/*_log.*)
    stopped_at: int  # job 1's checkpointed iteration just before it was signalled


def job_process(session: int, run_dir: Path) -> int | None:
    """The pid of the job (``python -m submitit.core._submit``) of ``session`` that writes
    ``run_dir``: the one with its metrics.csv open (the run's log keeps it open)."""
    target = str(run_dir / "metrics.csv")
    for entry in Path("/proc").iterdir():
        try:
            if not entry.name.isdigit() or os.getsid(int(entry.name)) != session:
                continue
            if b"submitit.core._submit" not in (entry / "cmdline").read_bytes():
                continue
            if any(os.readlink(fd) == target for fd in (entry / "fd").iterdir()):
                return int(entry.name)
        except OSError:  # gone meanwhile
            continue
    return None


def submitit_logs(sweep_dir: Path, jobs: list[Path]) -> dict[Path, str]:
    """Each job's submitit logs, told apart by the run directory their lines name."""
    logs = {}
    for folder in sweep_dir.glob(".submitit/*"):
        text = "".join(p.read_text() for p in sorted(folder.glob("*_log.*")))
        owners = [job for job in jobs if str(job) in text]
        if len(owners) == 1:
            logs[owners[0]] = text
    return logs


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Sweep:
    tmp = tmp_path_factory.mktemp("cluster")
    sweep_dir = tmp / "sweep"
    command = [sys.executable, "-m", "afor_trl.train", "-m", "hydra/launcher=local"]
    command += [*OVERRIDES, "seed=0,1", f"hydra.sweep.dir={sweep_dir}"]
    env = {**os.environ, "PYTHONPATH": str(REPO), "HYDRA_FULL_ERROR": "1"}
    env.pop("SUBMITIT_PREEMPT_SIGNAL", None)  # submitit's default: SIGUSR2
    # A session of its own: the controllers outlive the launching process if it dies.
    output = tmp / "output.txt"  # the launcher's (each job writes .submitit/<job id>/)
    with open(output, "w") as file:
        proc = subprocess.Popen(
            command, cwd=tmp, env=env, stdout=file, stderr=subprocess.STDOUT, start_new_session=True
        )
    try:
        stopped_at = -1
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline and proc.poll() is None:
            job = next(sweep_dir.glob("1_*"), None)
            if job is not None and (job / "checkpoint.pt").is_file():
                pid = job_process(proc.pid, job)
                if pid is not None:
                    stopped_at = torch.load(job / "checkpoint.pt", weights_only=True)["iteration"]
                    os.kill(pid, signal.SIGUSR2)  # what Slurm sends before the time limit
                    break
            time.sleep(0.1)
        proc.wait(timeout=150)
    finally:
        if proc.poll() != 0:  # still running, or failed: end its controllers and jobs too
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    jobs = sorted(p for p in sweep_dir.glob("[0-9]*_*") if p.is_dir())
    return Sweep(
        proc.returncode, output.read_text(), jobs, submitit_logs(sweep_dir, jobs), stopped_at
    )


def test_a_sweep_runs_each_job_to_the_end_through_submitit(sweep):
    assert sweep.returncode == 0, sweep.output[-3000:]
    assert [job.name[:2] for job in sweep.jobs] == ["0_", "1_"]
    for job in sweep.jobs:
        rows = read_metrics(job)
        assert [int(r["iteration"]) for r in rows] == list(range(1, ITERATIONS + 1))
        assert [int(r["frames"]) for r in rows] == [400 * (k + 1) for k in range(ITERATIONS)]
        state = torch.load(job / "checkpoint.pt", weights_only=True)
        assert (state["iteration"], len(state["history"])) == (ITERATIONS, ITERATIONS)
        best = torch.load(job / "best_checkpoint.pt", weights_only=True)
        assert best["iteration"] == ITERATIONS  # the one evaluation
    # Each job ran under submitit and handed the launcher its result.
    assert set(sweep.logs) == set(sweep.jobs)
    results = sorted((sweep.jobs[0].parent / ".submitit").glob("*/*_result.pkl"))
    assert len(results) == 2
    for result in results:
        with open(result, "rb") as file:
            outcome, job_return = pickle.load(file)
        assert (outcome, job_return.status) == ("success", JobStatus.COMPLETED)
    # The two seeds' runs: their own configs and different data.
    seeds = [OmegaConf.load(job / ".hydra" / "config.yaml").seed for job in sweep.jobs]
    assert seeds == [0, 1]
    first = [read_metrics(job)[0] for job in sweep.jobs]
    assert first[0]["train/reward"] != first[1]["train/reward"]
    assert "Requeued" not in sweep.logs[sweep.jobs[0]]
    assert "resumed" not in (sweep.jobs[0] / "train.log").read_text()


def test_a_signalled_job_is_requeued_and_continues_its_checkpoint(sweep):
    assert sweep.returncode == 0, sweep.output[-3000:]
    job = sweep.jobs[1]
    log = sweep.logs[job]
    # submitit caught the signal (a timeout: under 10 min of timeout_min, any is), saved the
    # same job again through the launcher's checkpoint() and requeued it; it started twice.
    assert "Caught signal SIGUSR2" in log and "this job is timed-out" in log
    assert re.search(r"Requeued job \S+ \(2 remaining timeouts\)", log), log[-3000:]
    assert log.count("Starting with JobEnvironment") == 2
    # The second attempt found the run directory's checkpoint (resume=auto) and went on.
    resumed = re.findall(
        r"resumed (\S+) at iteration (\d+), (\d+) frames", (job / "train.log").read_text()
    )
    assert len(resumed) == 1, (job / "train.log").read_text()[-3000:]
    path, iteration, frames = resumed[0]
    assert path == str(job / "checkpoint.pt")
    # The job ended the iteration under way and checkpointed it before handing the signal on
    # to submitit (afor_trl.interrupts): nothing past the last checkpoint before it is redone.
    assert "SIGUSR2: stopping after this iteration" in (job / "train.log").read_text()
    assert 1 <= sweep.stopped_at < int(iteration) <= ITERATIONS
    assert int(frames) == 400 * int(iteration)
    # Every iteration once: the history is the checkpoint's, the rest the second attempt's.
    assert [int(r["iteration"]) for r in read_metrics(job)] == list(range(1, ITERATIONS + 1))


def test_slurm_launcher_config_gives_the_sbatch_script_and_requeues(tmp_path, monkeypatch):
    """slurm.yaml through the plugin's launch(), stopped at submission: its sbatch script and
    executor. (submitit's Slurm executor only checks that an ``srun`` is on PATH.)"""
    fake = tmp_path / "bin" / "srun"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake.parent}{os.pathsep}{os.environ['PATH']}")
    sweep_dir = tmp_path / "sweep"
    overrides = ["hydra/launcher=slurm", "hydra.launcher.partition=gpu"]
    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        cfg = compose(
            "config", [*overrides, f"hydra.sweep.dir={sweep_dir}"], return_hydra_config=True
        )
    launcher = instantiate(cfg.hydra.launcher)
    launcher.setup(hydra_context=None, task_function=None, config=cfg)

    class Submitted(Exception):
        pass

    submitted = {}

    def map_array(executor, function, *args):
        submitted.update(executor=executor._executor, function=function, args=args)
        raise Submitted

    monkeypatch.setattr(submitit.AutoExecutor, "map_array", map_array)
    with pytest.raises(Submitted):
        launcher.launch([["seed=0"], ["seed=1"]], initial_job_idx=0)
    executor = submitted["executor"]
    assert isinstance(executor, submitit.SlurmExecutor)
    assert executor.max_num_timeout == 3
    assert submitted["function"] is launcher  # its checkpoint() resubmits the same job
    assert submitted["args"][0] == (["seed=0"], ["seed=1"])
    script = executor._make_submission_file_text("python -m submitit.core._submit", "uid")
    for line in (
        "--signal=USR2@120",
        "--time=720",
        "--partition=gpu",
        "--cpus-per-task=8",
        "--gpus-per-node=1",
        "--mem=32GB",
        f"--output={sweep_dir}/.submitit/%j/%j_0_log.out",
    ):
        assert f"#SBATCH {line}\n" in script, script
