"""The default torch threads (``train.threads: null``): a run's share of the cores, fewer
while other processes keep cores busy, measured from the kernel's counters."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest
import torch
from conftest import run_cli

from posetsearch.agent import threads
from posetsearch.agent.threads import Sample, ThreadChooser, busy_elsewhere, threads_for

needs_proc_stat = pytest.mark.skipif(
    not os.path.exists("/proc/stat"), reason="the load is read from /proc/stat (Linux)"
)


def test_the_rule_takes_the_cores_the_others_leave():
    assert threads_for(cap=2, cores=2, busy=0.05) == 2
    assert threads_for(cap=2, cores=2, busy=1.0) == 1  # one busy process: one thread
    assert threads_for(cap=2, cores=2, busy=0.4) == 2  # 40% of a core: still ours
    assert threads_for(cap=2, cores=2, busy=2.0) == 1  # at least one
    assert threads_for(cap=4, cores=16, busy=3.0) == 4  # never above the run's share
    assert threads_for(cap=16, cores=16, busy=5.2) == 11


def _spin(seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pass


@needs_proc_stat
def test_this_process_own_work_is_not_counted_as_load():
    """Spinning here must not read as another process's load: the load measured while this
    process spins stays near the load measured while it sleeps (counted with it, it would be
    a whole core higher on an idle machine)."""
    cores = os.cpu_count() or 1
    start = Sample.now()
    time.sleep(0.5)
    mid = Sample.now()
    _spin(0.5)
    end = Sample.now()
    resting, spinning = busy_elsewhere(start, mid, cores), busy_elsewhere(mid, end, cores)
    assert 0.0 <= spinning <= cores and 0.0 <= resting <= cores
    assert spinning <= resting + 0.35


@pytest.fixture
def hog():
    """A process that keeps one core busy."""
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    time.sleep(0.3)
    yield proc
    proc.kill()
    proc.wait()


@needs_proc_stat
@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="needs a second core for the other load")
def test_a_busy_core_elsewhere_lowers_the_count(hog):
    cores = os.cpu_count() or 1
    before = torch.get_num_threads()
    try:
        chooser = ThreadChooser(cap=cores, every=0.0)
        threads = chooser.start(step=0, min_span=0.5)
        assert chooser.busy >= 0.8  # the other process's core
        assert 1 <= threads <= cores - 1
        assert torch.get_num_threads() == threads
        assert chooser.changes == [(0, threads)]
        assert "busy elsewhere" in chooser.describe()
    finally:
        torch.set_num_threads(before)


@needs_proc_stat
def test_train_records_and_says_the_threads_it_chose(tiny_hopper, tmp_path, capsys):
    before = torch.get_num_threads()
    try:
        out = tmp_path / "run"
        code, text, err = run_cli(["train", tiny_hopper, "--out", out, "-q"], capsys)
        assert code == 0, err
        record = json.loads((out / "summary.json").read_text())["threads"]
        assert record["auto"] is True and record["cap"] == os.cpu_count()
        assert record["chosen"] and record["chosen"][0][0] == 0
        assert all(1 <= n <= record["cap"] for _, n in record["chosen"])
        assert "torch threads:" in text and "train.threads: null" in text
        assert torch.get_num_threads() == before  # the process is left as it was found
        # a fixed count is used as it is, and said so
        fixed = tmp_path / "fixed"
        args = ["train", tiny_hopper, "--out", fixed, "-q", "--set", "train.threads=1"]
        code, text, err = run_cli(args, capsys)
        assert code == 0, err
        record = json.loads((fixed / "summary.json").read_text())["threads"]
        assert record == {"auto": False, "cap": 1, "chosen": []}
        assert "torch threads: 1 (train.threads)" in text
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize(
    "line",
    [
        "cpu 1 2 3\n",  # four fields: too few for idle and iowait
        "cpu 1 2 x 4 5 6 7\n",  # a word among the numbers
        "cpu 1 2 3 4 5 6 nan\n",
        "cpu 1 2 3 -4 5 6 7\n",
        "intr 1 2 3 4 5 6 7\n",  # not the cpu line
        "",
    ],
)
def test_a_stat_file_that_cannot_be_read_as_counters_keeps_the_cap(line, tmp_path):
    stat = tmp_path / "stat"
    stat.write_text(line)
    assert threads._cpu_counters(str(stat)) is None
    stat.write_bytes(b"cpu \xff\xfe 1 2 3 4 5 6\n")
    assert threads._cpu_counters(str(stat)) is None


@needs_proc_stat
def test_the_kernel_stat_file_reads_as_counters():
    busy, total = threads._cpu_counters()
    assert 0 <= busy <= total and total > 0
