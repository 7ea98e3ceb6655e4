"""Every reader of an input file under seeded random corruption (issue 18 item 6).

:mod:`wandcal.bench.fuzz` draws each case from ``(seed, reader, case)`` alone; a reader must
accept the corrupted file or refuse it with a one-line ValueError naming the file (the CLI's
exit 2) — never another exception, and never a case past :data:`wandcal.bench.fuzz.HANG_S`.
A failure prints the seed and case number and the call that reproduces it
(``run_case(name, seed, case)``). ``wandcal bench fuzz --cases N --seed S`` runs more.

The case counts (2,900 in all) keep the file near 15 s on 2 shared cores (measured); the
OpenCV reader forks a child process per file (its parser corrupts its heap on some malformed
matrices), so it runs fewer cases.
"""

from __future__ import annotations

import numpy as np
import pytest

from wandcal.bench import fuzz
from wandcal.cli import main

SEED = 2026
CASES = {"OpenCV yml": 60, "scene.toml (preset)": 100}
DEFAULT_CASES = 150


@pytest.mark.parametrize("name", fuzz.target_names())
def test_reader_accepts_or_refuses_with_a_clear_error(name):
    result = fuzz.fuzz_target(name, seed=SEED, cases=CASES.get(name, DEFAULT_CASES))
    assert not result.failures, "\n".join(f.describe() for f in result.failures[:10])
    assert result.accepted + result.refused == result.n_cases
    assert result.refused > 0  # the corruption reaches the checks: a harness that only rewrote the seed fails here


def test_cases_are_reproducible_one_by_one():
    data, what = fuzz.fuzz_input("observations.csv", 7, 11)
    assert fuzz.fuzz_input("observations.csv", 7, 11) == (data, what)
    assert fuzz.fuzz_input("observations.csv", 7, 12)[0] != data or fuzz.fuzz_input("observations.csv", 8, 11)[0] != data
    outcome = fuzz.run_case("observations.csv", 7, 11)
    assert outcome.case == 11 and outcome.seed == 7 and "run_case('observations.csv', 7, 11)" in outcome.reproduce()


def test_a_failure_names_seed_case_and_how_to_reproduce(monkeypatch):
    """A reader that raises anything but ValueError is reported with its seed and case."""
    target = fuzz.TARGETS[0]
    def read(path):
        if path.read_bytes() != target.seed():
            raise KeyError("boom")
        return target.read(path)

    monkeypatch.setattr(fuzz, "TARGETS", (fuzz.FuzzTarget(target.name, target.file_name, target.seed, read),))
    result = fuzz.fuzz_target(target.name, seed=0, cases=5)
    assert [f.case for f in result.failures] == [0, 1, 2, 3, 4]
    assert all(f.error == "KeyError: 'boom'" for f in result.failures)
    text = result.failures[0].describe()
    assert f"seed 0 case {result.failures[0].case}" in text and "run_case(" in text


def test_hang_is_a_failure(monkeypatch):
    target = fuzz.TARGETS[0]

    def slow(path):
        if path.read_bytes() != target.seed():
            while True:
                np.sqrt(2.0)
        return target.read(path)

    monkeypatch.setattr(fuzz, "TARGETS", (fuzz.FuzzTarget(target.name, target.file_name, target.seed, slow),))
    result = fuzz.fuzz_target(target.name, seed=0, cases=2, hang_s=0.2)
    assert [f.case for f in result.failures] == [0, 1] and result.failures[0].error.startswith("hang")


def test_bench_fuzz_prints_a_row_per_reader(capsys):
    assert main(["bench", "fuzz", "--cases", "3", "--seed", "5"]) == 0
    out = capsys.readouterr().out
    assert "seed 5, 3 cases per reader" in out
    for name in fuzz.target_names():
        assert name in out
    assert main(["bench", "fuzz", "--cases", "0"]) == 2
