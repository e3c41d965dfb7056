"""The sbatch scripts of docs/deploy.md ("Slurm"), run through ``sbatch`` on a
one-node Slurm made on this machine (scripts/slurmlocal.py): a plan whose field the
allocation's tasks relax, and a scenario batch farmed over them."""
import json
import re
import sys

import pytest

from conftest import OFFICE, ROOT, tool

sys.path.insert(0, str(ROOT / "scripts"))
from make_scen import make, write_scen  # noqa: E402
from slurmlocal import OneNodeSlurm, why_not  # noqa: E402

from harmonic_mpi.maps import load_map  # noqa: E402

pytestmark = pytest.mark.slow
SCRIPTS = ROOT / "scripts" / "slurm"
TASKS = ["--ntasks", 3, "--overcommit", "--time", 3]   # 3 ranks on a 2-core node; minutes
WHY = why_not() or (None if tool("harmonic-plan") and tool("mpiexec") else
                    "mpiexec or the installed harmonic-plan is missing")


@pytest.fixture(scope="module")
def slurm():
    if WHY:
        pytest.skip(WHY)
    with OneNodeSlurm() as cluster:
        yield cluster


def _outputs(folder, job):
    return {p.suffix: p.read_text() for p in folder.glob(f"*-{job}.*")}


def test_the_docs_show_the_scripts_as_they_are():
    """docs/deploy.md's sbatch blocks are the files the test runs, word for word."""
    doc = (ROOT / "docs" / "deploy.md").read_text()
    blocks = re.findall(r"```bash\n(#!/bin/bash\n.*?)```", doc, flags=re.S)
    assert sorted(blocks) == sorted(p.read_text() for p in SCRIPTS.glob("*.sbatch"))


def test_a_plan_job_relaxes_on_every_task_of_the_allocation(slurm, tmp_path):
    rc, job = slurm.sbatch(SCRIPTS / "plan.sbatch", OFFICE, 3, 3, 90, 60, "--solver", "sor",
                           options=TASKS, cwd=tmp_path)
    out = _outputs(tmp_path, job)
    assert rc == 0, out
    got = json.loads(out[".json"])
    assert got["arrived"] and got["path"][0] == [3, 3] and got["path"][-1] == [90, 60]
    # rank 0 the master, the two other tasks a strip each
    assert got["ranks"] == 3 and len(got["decomposition"]["rows"]) == 2, got["decomposition"]


def test_a_scenario_batch_is_farmed_over_the_tasks(slurm, tmp_path):
    scen = tmp_path / "office.scen"
    write_scen(scen, OFFICE.name, load_map(OFFICE).blocked.shape,
               make(load_map(OFFICE).blocked, 40, 4, seed=5))
    rc, job = slurm.sbatch(SCRIPTS / "scen.sbatch", OFFICE, scen, options=TASKS,
                           cwd=tmp_path)
    out = _outputs(tmp_path, job)
    assert rc == 0, out
    lines = [json.loads(line) for line in out[".jsonl"].splitlines()]
    records, summary = lines[:-1], lines[-1]["summary"]
    assert len(records) == 40 and all(r["found"] and r["valid"] for r in records)
    assert summary["ranks"] == 3 and summary["queries"] == 40 and summary["valid"] == 40


def test_a_script_given_too_few_arguments_fails_with_one_line(slurm, tmp_path):
    rc, job = slurm.sbatch(SCRIPTS / "plan.sbatch", OFFICE, 3, 3, options=TASKS, cwd=tmp_path)
    out = _outputs(tmp_path, job)
    assert rc != 0
    assert out[".err"].strip() == "plan.sbatch: error: give MAP SX SY GX GY [harmonic-plan options]"
