"""``stance fit-group``: its refusals (one line, status 2, before any fit).  The whole command on
the shared recordings runs in benchmarks/real_groups.py and notebook 09 (test_notebook_09.py)."""

import pytest

from stance_jax.cli import main


def _error(capsys, argv) -> str:
    try:
        status = main(["fit-group", *argv])
    except SystemExit as exit_:  # argparse's refusals
        status = exit_.code
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.fixture
def files(tmp_path):
    """Empty stand-ins named like the shared recordings (the refusals come before reading)."""
    for name in (
        "control_1_trial_0",
        "control_1_trial_1",
        "control_2_trial_0",
        "patient_1_trial_0",
    ):
        (tmp_path / f"{name}.tsv").write_text("")
    return tmp_path


def test_a_glob_without_files(capsys, files):
    line = _error(capsys, ["--group", f"a={files}/nothing_*.tsv"])
    assert "--group a=" in line and "no file matches" in line


def test_a_file_in_two_groups(capsys, files):
    line = _error(capsys, ["--group", f"a={files}/control_*", "--group", f"b={files}/*_1_trial_0*"])
    assert "control_1_trial_0.tsv: in groups 'a' and 'b'" in line


def test_a_subject_in_two_groups(capsys, files):
    argv = ["--group", f"a={files}/control_1_trial_0*", "--group", f"b={files}/control_1_trial_1*"]
    line = _error(capsys, argv)
    assert "subject 'control_1' has trials in groups 'a' and 'b'" in line


def test_one_subject_is_not_a_group_comparison(capsys, files):
    assert "1 subject; expected at least two" in _error(
        capsys, ["--group", f"a={files}/control_1_*"]
    )


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--group", "a"], "expected NAME=GLOB"),
        (["--group", "1a=x*"], "expected NAME=GLOB"),
        (["--group", "a=x", "--subject-pattern", "("], "not a regular expression"),
        (["--group", "a=x", "--subject-pattern", "S.*"], "expected a group that captures"),
        (["--group", "a=x", "--draws", "0"], "--draws"),
    ],
)
def test_bad_options(capsys, argv, words):
    assert words in _error(capsys, argv)


def test_repeated_and_too_many_groups(capsys, files):
    g = f"{files}/control_1*"
    assert "given twice" in _error(capsys, ["--group", f"a={g}", "--group", f"a={g}"])
    three = ["--group", f"a={g}", "--group", f"b={files}/control_2*", "--group", f"c={files}/p*"]
    assert "3 groups; expected one or two" in _error(capsys, three)
