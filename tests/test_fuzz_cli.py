"""Fuzzing the command line: any argument vector gives a running emulator or one line and exit 2.

Vectors are drawn from the real options with odd values (numbers that are
NaN, infinite, huge or negative, malformed URLs, addresses and home
locations, files that are missing, directories, or hold arbitrary text)
and arbitrary tokens. `build()` runs in-process (what `main()` does before
READY): it must either return, and everything it opened is closed again,
or raise `UsageError` with one line (exit 2); `--help` exits 0. A few
corpus vectors also run as real processes.
"""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sitl import main as cli
from tests.fuzz_support import CORPUS_DIR, corpus, fuzz_settings, recorded

#: Stands for the scratch directory in drawn and corpus vectors.
SCRATCH = "@SCRATCH@"
#: Whatever else the vector says, nothing is sent to or bound on a fixed port.
SAFE = ["--no-out", "--tcp", "127.0.0.1:0", "--xbee", "none", "--no-log", "--state-dir", f"{SCRATCH}/state"]


@pytest.fixture(scope="module")
def scratch() -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        (root / "a_file").write_text("not a directory\n")
        (root / "dir").mkdir()
        (root / "ok.parm").write_text("SYSID_THISMAV 3\n")
        (root / "bad.parm").write_text("SYSID_THISMAV 1\n,\n")
        (root / "rc.csv").write_text("time_s,ch1\n0,1500\n")
        yield root


odd_number = st.one_of(
    st.floats().map(repr), st.integers(-10**20, 10**20).map(str),
    st.sampled_from(["nan", "inf", "-inf", "1e9", "1e300", "-1", "0", "1e-30", "1e-4", "0.0001", "x", "", "1_0",
                     "0x10", "255", "256"]),
)
path = st.sampled_from([f"{SCRATCH}/{p}" for p in ("a_file", "dir", "ok.parm", "bad.parm", "rc.csv", "missing",
                                                    "missing/deeper", "new.tlog")] + ["", "/dev/null"])
url = st.one_of(
    st.sampled_from(["udpin:127.0.0.1:0", "tcpin:127.0.0.1:0", "udpout:127.0.0.1:0", "udp:127.0.0.1:0",
                     "bogus:1:2", "udpout:", "tcp:127.0.0.1:99999", "tcp:127.0.0.1:-1", "127.0.0.1:0", "pty,0",
                     "pty,abc", f"pty:{SCRATCH}/link", f"pty:{SCRATCH}/a_file", "pty:", ":"]),
    st.builds(lambda s, p: f"{s}:127.0.0.1:{p}", st.sampled_from(["udpin", "tcpin", "tcp", "x"]), odd_number),
)
home = st.one_of(st.lists(odd_number, min_size=0, max_size=6).map(",".join),
                 st.sampled_from(["41,-87,180,0", "91,0,0,0", "0,181,0,0", "41,-87,nan,0", "41,-87,1e300,0"]))
option = st.one_of(
    st.tuples(st.sampled_from(["--speedup", "-I", "--instance", "--duration", "--seed"]), odd_number),
    st.tuples(st.sampled_from(["--tcp"]), st.sampled_from(["127.0.0.1:0", ":0", "0", "127.0.0.1:65536", "x:y",
                                                           "", "127.0.0.1:", "[::1]:0"])),
    st.tuples(st.just("--out"), url),
    st.tuples(st.just("--xbee"), st.one_of(url, st.sampled_from(["none", "tcp:127.0.0.1:0", "pty"]))),
    st.tuples(st.sampled_from(["--defaults", "--state-dir", "--rc-file"]), path),
    st.tuples(st.just("--surface"), st.one_of(odd_number, st.sampled_from(["linoleum", "carpet", "turf", "ice"]))),
    st.tuples(st.just("--home"), home),
    st.tuples(st.sampled_from(["--no-out", "-w", "--wipe", "--no-log", "-h", "--bogus", "--speedup", "-"])),
    st.tuples(st.text(max_size=12)),
)


def _argv(vector: list[str], root: Path) -> list[str]:
    return [a.replace(SCRATCH, str(root)) for a in SAFE + vector]


def check_build(vector: list[str], root: Path) -> None:
    """build() returns (and is shut down again) or raises a one-line UsageError; --help exits 0."""
    argv = _argv(vector, root)
    # Relative paths (an empty --state-dir is ".") land in the scratch directory.
    (root / "cwd").mkdir(exist_ok=True)
    try:
        with contextlib.chdir(root / "cwd"), contextlib.redirect_stdout(io.StringIO()), \
                contextlib.redirect_stderr(io.StringIO()):
            sim, ready, duration = cli.build(argv)
    except cli.UsageError as exc:  # main() prints it on one line, exit 2
        assert str(exc)
        return
    except SystemExit as exc:  # --help
        assert exc.code == 0 and ("-h" in argv or "--help" in argv)
        return
    with contextlib.redirect_stderr(io.StringIO()):
        cli._shut_down(sim)
    assert duration is None or duration >= 0


@fuzz_settings(600)
@given(options=st.lists(option, max_size=8))
def test_any_command_line_builds_or_is_one_line_exit_2(scratch, options):
    vector = [a for opt in options for a in opt]
    with recorded("cli", "argv", json.dumps(vector).encode(), "json"):
        check_build(vector, scratch)


def _vectors(names: tuple[str, ...] = ()) -> list[list[str]]:
    return [json.loads(p.read_text()) for p in corpus("cli") if not names or p.stem in names]


def test_corpus_replays_cleanly(scratch):
    for vector in _vectors():
        check_build(vector, scratch)


@pytest.mark.e2e
def test_corpus_as_real_processes_exit_0_or_2_with_one_line(scratch):
    """Corpus vectors as the installed console script: exit 0, or 2 with one line; no traceback."""
    vectors = _vectors(("defaults-separators-only", "newline-in-argument", "speedup-nan", "good", "help"))
    assert len(vectors) == 5, CORPUS_DIR / "cli"
    script = Path(sys.executable).with_name("hytaq-sitl")
    for vector in vectors:
        argv = _argv(vector, scratch) + ([] if "--duration" in vector else ["--duration", "0"])
        run = subprocess.run([str(script), *argv], capture_output=True, text=True, timeout=60, cwd=scratch)
        assert run.returncode in (0, 2), run.stderr
        assert "Traceback" not in run.stderr
        if run.returncode == 2:
            assert len(run.stderr.strip().splitlines()) == 1, run.stderr
