"""The local Slurm test cluster: config rendering, and real jobs through sbatch and submitit."""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import pytest
from slurm_cluster import (
    ClusterPathError,
    ClusterPaths,
    LocalSlurm,
    NodeResources,
    Ports,
    parse_scontrol_jobs,
    render_slurm_conf,
)


def _process_gone(pid: int) -> bool:
    """True when `pid` no longer runs; a zombie waiting for its reaper counts as gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"

SLURMD_C = (
    "NodeName=vm CPUs=8 Boards=1 SocketsPerBoard=2 CoresPerSocket=2 ThreadsPerCore=2 RealMemory=31999\n"
    "UpTime=0-01:02:03\n"
)


def test_node_resources_parse_slurmd_c() -> None:
    node = NodeResources.from_slurmd_c(SLURMD_C)
    assert node == NodeResources(
        cpus=8, boards=1, sockets_per_board=2, cores_per_socket=2, threads_per_core=2, real_memory_mb=31999
    )


def test_node_resources_reject_output_without_memory() -> None:
    with pytest.raises(ValueError, match="RealMemory"):
        NodeResources.from_slurmd_c("NodeName=vm CPUs=2 Boards=1 SocketsPerBoard=1 CoresPerSocket=2 ThreadsPerCore=1")


def test_rendered_conf_keeps_everything_under_root(tmp_path: Path) -> None:
    paths = ClusterPaths.under(tmp_path)
    conf = render_slurm_conf(paths, Ports(slurmctld=31000, slurmd=31001), NodeResources.from_slurmd_c(SLURMD_C))
    settings = dict(line.split("=", 1) for line in conf.splitlines() if not line.startswith(("NodeName", "Partition")))
    assert settings["SlurmctldPort"] == "31000"
    assert settings["SlurmdPort"] == "31001"
    assert settings["AuthInfo"] == f"socket={paths.munge_socket}"
    assert settings["ProctrackType"] == "proctrack/linuxproc"
    assert settings["TaskPlugin"] == "task/none"
    for key in ("StateSaveLocation", "SlurmdSpoolDir", "SlurmctldPidFile", "SlurmdLogFile"):
        assert Path(settings[key]).is_relative_to(paths.root), key
    assert "NodeName=localhost NodeAddr=127.0.0.1 CPUs=8" in conf
    assert "RealMemory=31999" in conf
    assert "PartitionName=debug Nodes=localhost Default=YES" in conf


def test_parse_scontrol_jobs_reads_array_tasks() -> None:
    text = (
        "JobId=7 ArrayJobId=7 ArrayTaskId=0 JobName=wrap JobState=COMPLETED Reason=None ExitCode=0:0\n"
        "JobId=8 ArrayJobId=7 ArrayTaskId=1 JobName=wrap JobState=RUNNING Reason=None ExitCode=0:0\n"
    )
    records = parse_scontrol_jobs(text)
    assert [(r.job_id, r.array_task_id, r.state) for r in records] == [("7", "0", "COMPLETED"), ("8", "1", "RUNNING")]
    assert [r.finished for r in records] == [True, False]


def test_cluster_rejects_socket_paths_that_are_too_long(tmp_path: Path) -> None:
    with pytest.raises(ClusterPathError, match="too long"):
        LocalSlurm(tmp_path / ("d" * 120))


def test_cluster_rejects_a_non_empty_directory() -> None:
    # a short folder: pytest's own (longer under xdist) could first fail the socket-length check
    with tempfile.TemporaryDirectory(prefix="gs-", dir="/tmp") as folder:
        (Path(folder) / "stale.txt").write_text("left over")
        with pytest.raises(ClusterPathError, match="empty"):
            LocalSlurm(Path(folder))


@pytest.mark.slurm
def test_sbatch_wrap_job_writes_its_file(slurm_cluster: LocalSlurm, tmp_path: Path) -> None:
    out = tmp_path / "hello.txt"
    job_id = slurm_cluster.sbatch(
        ["--chdir", str(tmp_path), "--output", str(tmp_path / "job.log"), "--wrap", f'echo "job $SLURM_JOB_ID" > {out}']
    )
    (record,) = slurm_cluster.wait_for_job(job_id, timeout_s=60)
    assert record.state == "COMPLETED"
    assert record.exit_code == "0:0"
    assert out.read_text() == f"job {job_id}\n"


@pytest.mark.slurm
def test_job_array_runs_every_task(slurm_cluster: LocalSlurm, tmp_path: Path) -> None:
    job_id = slurm_cluster.sbatch(
        [
            "--array=0-2",
            "--chdir",
            str(tmp_path),
            "--output",
            str(tmp_path / "task_%a.log"),
            "--wrap",
            f"echo $((SLURM_ARRAY_TASK_ID * 10)) > {tmp_path}/task_$SLURM_ARRAY_TASK_ID.txt",
        ]
    )
    records = slurm_cluster.wait_for_job(job_id, timeout_s=60)
    assert sorted(r.array_task_id for r in records) == ["0", "1", "2"]
    assert {r.state for r in records} == {"COMPLETED"}
    assert [(tmp_path / f"task_{i}.txt").read_text() for i in range(3)] == ["0\n", "10\n", "20\n"]


@pytest.mark.slurm
def test_submitit_runs_functions_and_map_array(
    slurm_cluster: LocalSlurm,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    submitit = pytest.importorskip("submitit")
    for key in [key for key in os.environ if key.startswith("SLURM_")]:
        monkeypatch.delenv(key)
    for key, value in slurm_cluster.env.items():
        monkeypatch.setenv(key, value)

    # Local functions: cloudpickle ships them by value, so the job needs no import of this module.
    def where_am_i(offset: int) -> tuple[str, str, int]:
        return sys.executable, os.environ["SLURM_JOB_ID"], os.getpid() + offset

    def square(x: int) -> tuple[int, str]:
        return x * x, os.environ["SLURM_ARRAY_TASK_ID"]

    executor = submitit.AutoExecutor(folder=tmp_path / "submitit", cluster="slurm")
    executor.update_parameters(timeout_min=5, slurm_partition="debug", cpus_per_task=1)
    assert executor.cluster == "slurm"

    job = executor.submit(where_am_i, 0)
    python, job_id, pid = job.result()
    assert python == sys.executable
    assert job_id == job.job_id
    assert pid != os.getpid()

    jobs = executor.map_array(square, [2, 3, 4])
    results = [j.result() for j in jobs]
    assert [value for value, _ in results] == [4, 9, 16]
    assert sorted(task for _, task in results) == ["0", "1", "2"]


@pytest.mark.slurm
def test_stop_cancels_jobs_and_removes_everything(tmp_path: Path) -> None:
    reason = LocalSlurm.unavailable_reason()
    if reason is not None:
        pytest.skip(reason)
    pid_file = tmp_path / "job.pid"
    # Unix socket paths are limited to 107 bytes: pytest's tmp_path for this long test name can exceed it
    base = Path(tempfile.mkdtemp(prefix="gss", dir="/tmp"))
    try:
        with LocalSlurm(base / "cluster") as cluster:
            daemons = cluster.daemon_pids
            assert set(daemons) == {"munged", "slurmctld", "slurmd"}
            job_id = cluster.sbatch(["--output", "/dev/null", "--wrap", f"echo $$ > {pid_file}; exec sleep 300"])
            deadline = time.monotonic() + 30
            while not (pid_file.exists() and pid_file.read_text().strip()) and time.monotonic() < deadline:
                time.sleep(0.1)
            (record,) = cluster.jobs(job_id)
            assert record.state == "RUNNING"
            job_pid = int(pid_file.read_text())
        assert cluster.daemon_pids == {}
        assert all(_process_gone(pid) for pid in [*daemons.values(), job_pid])
        assert not (base / "cluster").exists()
    finally:  # a failed assertion must not leave the folder in /tmp
        shutil.rmtree(base, ignore_errors=True)
