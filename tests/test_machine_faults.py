"""Faults of the machine, done for real: damaged cache entries, full and read-only disks, SIGKILL, concurrent writers.

How each fault is made:

- a damaged cache entry: the library built by one process is truncated in place to 1 000
  bytes, or overwritten with garbage, or its build record removed or garbled; a *new*
  process then asks for it (a process that has the library mapped would die of SIGBUS on
  an in-place truncation, which is the original failure);
- a full disk: a 2 MiB ``tmpfs`` mounted for the test (we are root in CI containers); where
  ``mount`` is refused the full-disk tests are skipped with that reason, and the simulate
  case runs under ``RLIMIT_FSIZE`` instead (the writes fail with EFBIG rather than ENOSPC);
- a read-only output: a ``tmpfs`` mounted read-only (root ignores permission bits, so
  ``chmod`` cannot make a folder unwritable for it); a non-root run uses ``chmod 0o500``;
- a kill: ``SIGKILL`` of a real child process at a chosen point of a save. The child prints
  ``AT <point>`` and blocks reading its stdin there (its ``os.replace`` or compiler call is
  wrapped by the test harness, not by symform), so the kill lands exactly at that point:
  no sleeps, no timing;
- concurrent writers: real processes released together from such a barrier, and a Dask
  ``LocalCluster`` of two worker processes.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, TINY
from symform import fileio, native

IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
needs_cc = pytest.mark.skipif(not native.available(), reason="no C compiler: the compiled path cannot be tested")


def env(**extra) -> dict:
    e = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    e.update({k: str(v) for k, v in extra.items()})
    return e


# ---------------------------------------------------------------------- small file systems
def _mount_tmpfs(path: Path, options: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    if not IS_ROOT:
        return False
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True)
    return r.returncode == 0


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs (the issue's full disk); skipped where mounting is refused."""
    d = tmp_path / "disk"
    if not _mount_tmpfs(d, "size=2m"):
        pytest.skip("cannot mount a tmpfs here (not root, or mount refused): no real full disk")
    yield d
    subprocess.run(["umount", "-l", str(d)], check=False)


@pytest.fixture
def read_only_dir(tmp_path):
    """A folder this process cannot write: a read-only tmpfs (root), else chmod 0o500."""
    d = tmp_path / "ro"
    if _mount_tmpfs(d, "size=1m,ro"):
        yield d, "read-only tmpfs", "Read-only file system"
        subprocess.run(["umount", "-l", str(d)], check=False)
        return
    if IS_ROOT:
        pytest.skip("root and mount refused: no way to make a folder unwritable")
    d.chmod(0o500)
    yield d, "chmod 0o500", "Permission denied"
    d.chmod(0o700)


def fill(disk: Path, leave: int) -> None:
    """Fill ``disk`` until ``leave`` bytes remain free."""
    st = os.statvfs(disk)
    free = st.f_bavail * st.f_frsize
    (disk / "filler").write_bytes(b"\0" * max(free - leave, 0))


def temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob(".*") if p.name.endswith(".tmp") or ".stage-" in p.name)


# ---------------------------------------------------------------------- the child harness
HARNESS = r'''
import json, os, sys, warnings
mode, point, target = sys.argv[1:4]

def block(tag):                      # the event the parent waits for; then it kills us (or says go)
    print("AT " + tag, flush=True)
    sys.stdin.readline()

_replace = os.replace
def replace(a, b):
    hit = str(b).endswith(target)
    if hit and point == "before-rename":
        block(point)
    _replace(a, b)
    if hit and point == "after-rename":
        block(point)
os.replace = replace

if mode == "file":
    from symform import fileio
    new = bytes(range(256)) * 4096
    if point == "writing":
        def w(fh):
            fh.write(new[:len(new) // 2]); fh.flush(); block(point); fh.write(new[len(new) // 2:])
        fileio.atomic_write(target, w)
    else:
        fileio.write_bytes(target, new)
    print("DONE", flush=True)
elif mode == "compile":
    import casadi as ca, numpy as np
    from symform import native
    if point == "compiled":
        import subprocess
        _run = subprocess.run
        def run(*a, **k):
            r = _run(*a, **k); block(point); return r
        native.subprocess.run = run
    x = ca.SX.sym("x", 3)
    f = ca.Function(os.environ["FN_NAME"], [x], [ca.sin(x) * 2 + 1, ca.cos(x)])
    if point == "barrier":
        block(point)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        loop = native.compile_loop(f)
    done, (Y, C) = loop.run(np.zeros(3), 5)
    print(json.dumps({"cached": loop.info.cached, "key": loop.info.key, "lib": str(loop.info.library),
                      "Y": Y.tolist(), "warnings": [(w.category.__name__, str(w.message)) for w in rec]}),
          flush=True)
elif mode == "result":
    from symform.simulate import SimulationResult
    r = SimulationResult.load(os.environ["RESULT_SRC"])
    r.meta["saved_by"] = "the new save"
    r.x[-1, 0] += 1.0                    # other arrays too: the npz differs from the previous one
    r.save(os.environ["RESULT_DST"])
    print("DONE", flush=True)
elif mode == "many":
    from symform import fileio
    if point == "barrier":
        block(point)
    for k in range(200):
        fileio.write_bytes(target, (os.environ["TAG"] * 1000).encode())
    print("DONE", flush=True)
elif mode == "folder":
    from symform import fileio
    tag = point.split(":")[0]
    with fileio.staged_dir(target) as d:
        for k, name in enumerate(("a.txt", "b.txt", "c.txt")):
            fileio.write_text(d / name, f"{tag} {name}\n")
            if k == 0 and point.endswith(":block"):
                block(point)
    print("DONE", flush=True)
'''


class Child:
    """A harness process: ``Child(tmp, mode, point, target)``; ``wait_at()`` reads up to its ``AT`` line."""

    def __init__(self, tmp: Path, mode: str, point: str, target, **extra_env):
        script = tmp / "harness.py"
        if not script.exists():
            script.write_text(HARNESS)
        self.proc = subprocess.Popen([sys.executable, str(script), mode, point, str(target)], env=env(**extra_env),
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, cwd=tmp)

    def wait_at(self) -> str:
        line = self.proc.stdout.readline()
        assert line.startswith("AT "), (line, self.proc.stderr.read() if self.proc.poll() is not None else "")
        return line.split()[1]

    def go(self) -> None:
        self.proc.stdin.write("go\n")
        self.proc.stdin.flush()

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=60)
        assert self.proc.returncode == -signal.SIGKILL

    def finish(self) -> str:
        out, err = self.proc.communicate(timeout=300)
        assert self.proc.returncode == 0, (out, err)
        return out


def compile_child(tmp: Path, cache: Path, name: str, point: str = "none", suffix: str = ".so") -> dict:
    out = Child(tmp, "compile", point, suffix, SYMFORM_CACHE=cache, FN_NAME=name).finish()
    return json.loads(out.strip().splitlines()[-1])


# ====================================================================== the compile cache
@needs_cc
@pytest.mark.parametrize("damage", ["truncated", "garbage", "no record", "garbled record"])
def test_a_damaged_cache_entry_is_rebuilt_never_loaded(damage, tmp_path):
    """The issue's first two rows: the entry is detected before dlopen, removed, rebuilt; one line says so."""
    cache = tmp_path / "cache"
    name = "fault_fn_" + damage.replace(" ", "_")
    first = compile_child(tmp_path, cache, name)
    lib = Path(first["lib"])
    assert not first["cached"] and native.check_entry(lib, first["key"]) is None
    record = lib.with_name(lib.name + ".json")
    if damage == "truncated":                         # in place, as a partial copy leaves it (Bus error 135 before)
        with open(lib, "r+b") as fh:
            fh.truncate(1000)
    elif damage == "garbage":
        size = lib.stat().st_size
        with open(lib, "r+b") as fh:
            fh.write(np.random.default_rng(1).bytes(size))
    elif damage == "no record":
        record.unlink()
    else:
        record.write_text("{not json")
    assert native.check_entry(lib, first["key"]) is not None
    again = compile_child(tmp_path, cache, name)
    assert not again["cached"], "expected a rebuild, the damaged entry must not be loaded"
    assert again["key"] == first["key"] and again["lib"] == first["lib"]
    # the same C from the same compiler: the same numbers, bit for bit
    assert again["Y"] == first["Y"]
    lines = [m for c, m in again["warnings"] if c == "CacheWarning"]
    assert len(lines) == 1 and len(lines[0].splitlines()) == 1 and str(lib) in lines[0], again["warnings"]
    assert "rebuilt" in lines[0]
    assert native.check_entry(lib, first["key"]) is None
    if damage == "truncated":                                # and the rebuilt entry is then used as is
        third = compile_child(tmp_path, cache, name)
        assert third["cached"] and third["warnings"] == []


def _tiny_fn(name):
    import casadi as ca

    x = ca.SX.sym("x", 3)
    return ca.Function(name, [x], [ca.sin(x) * 2 + 1, ca.cos(x)])


@needs_cc
@pytest.mark.parametrize("how", ["not a folder", "read-only mount", "full disk"])
def test_an_unwritable_cache_folder_falls_back_to_a_temporary_one(how, tmp_path, monkeypatch):
    if how == "not a folder":
        (tmp_path / "file").write_text("x")
        cache = tmp_path / "file" / "cache"                  # mkdir: NotADirectoryError, whoever we are
    elif how == "read-only mount":
        cache = tmp_path / "ro"
        if not _mount_tmpfs(cache, "size=1m,ro"):
            pytest.skip("cannot mount a read-only tmpfs here")
    else:
        cache = tmp_path / "disk"
        if not _mount_tmpfs(cache, "size=64k"):
            pytest.skip("cannot mount a tmpfs here")
        fill(cache, 0)
    try:
        monkeypatch.setenv("SYMFORM_CACHE", str(cache))
        monkeypatch.setattr(native, "_FALLBACK", {})
        monkeypatch.setattr("tempfile.tempdir", str(tmp_path / "tmp"))
        (tmp_path / "tmp").mkdir()
        with pytest.warns(native.CacheWarning) as rec:
            loop = native.compile_loop(_tiny_fn("fallback_fn_" + how.replace(" ", "_").replace("-", "_")))
        msgs = [str(w.message) for w in rec if w.category is native.CacheWarning]
        assert len(msgs) == 1 and len(msgs[0].splitlines()) == 1 and str(cache) in msgs[0], msgs
        assert loop.info.library.parent.parent == tmp_path / "tmp"
        done, (Y, _) = loop.run(np.zeros(3), 2)
        assert done == 2 and np.allclose(Y[0], 1.0, rtol=0, atol=1e-15)   # sin(0)*2+1, exactly 1 in IEEE
        import warnings

        with warnings.catch_warnings():                       # said once per process, not per library
            warnings.simplefilter("error", native.CacheWarning)
            native.compile_loop(_tiny_fn("fallback_fn2_" + how.replace(" ", "_").replace("-", "_")))
    finally:
        if how != "not a folder":
            subprocess.run(["umount", "-l", str(cache)], check=False)


@needs_cc
def test_two_processes_compiling_into_one_empty_cache_both_succeed_alike(tmp_path):
    """Released together from a barrier: one compiles, the other waits on the entry's lock and loads it."""
    cache = tmp_path / "cache"
    kids = [Child(tmp_path, "compile", "barrier", ".so", SYMFORM_CACHE=cache, FN_NAME="race_fn") for _ in range(2)]
    for k in kids:
        assert k.wait_at() == "barrier"
    for k in kids:
        k.go()
    outs = [json.loads(k.finish().strip().splitlines()[-1]) for k in kids]
    assert outs[0]["Y"] == outs[1]["Y"] and outs[0]["key"] == outs[1]["key"]
    assert sorted(o["cached"] for o in outs) == [False, True], "expected exactly one compile"
    assert all(o["warnings"] == [] for o in outs)
    names = sorted(p.name for p in cache.iterdir())
    stem = outs[0]["key"][:32]
    assert names == [f"{stem}.lock", f"{stem}.so", f"{stem}.so.json"], names


@needs_cc
def test_dask_workers_share_one_cache(tmp_path):
    """A LocalCluster of two worker processes compiling the same function into one empty shared cache."""
    distributed = pytest.importorskip("distributed", reason="dask.distributed is not installed (extra 'dask')")
    cache = str(tmp_path / "cache")

    def job(cache_dir):
        import os

        import numpy as np

        os.environ["SYMFORM_CACHE"] = cache_dir
        from symform import native as nat

        import casadi as ca

        x = ca.SX.sym("x", 3)
        loop = nat.compile_loop(ca.Function("dask_fn", [x], [ca.sin(x) * 2 + 1, ca.cos(x)]))
        _, (Y, _) = loop.run(np.zeros(3), 5)
        return loop.info.cached, loop.info.key, Y.tolist(), os.getpid()

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  env={"PYTHONPATH": str(ROOT)}) as cluster, distributed.Client(cluster) as client:
        workers = list(client.scheduler_info()["workers"])
        assert len(workers) == 2
        futs = [client.submit(job, cache, workers=[w], pure=False) for w in workers]
        res = client.gather(futs)
    assert len({r[3] for r in res}) == 2, "expected the two jobs in two processes"
    assert res[0][1:3] == res[1][1:3]
    assert sorted(r[0] for r in res) == [False, True], "expected exactly one compile"
    stem = res[0][1][:32]
    assert sorted(p.name for p in Path(cache).iterdir()) == [f"{stem}.lock", f"{stem}.so", f"{stem}.so.json"]


# ====================================================================== SIGKILL during saves
@pytest.mark.parametrize("point", ["writing", "before-rename", "after-rename"])
def test_kill_9_during_a_save_leaves_the_old_file_or_the_new_one(point, tmp_path):
    target = tmp_path / "data.bin"
    old = b"old content\n" * 1000
    fileio.write_bytes(target, old)
    new = bytes(range(256)) * 4096                          # what the child writes (HARNESS)
    child = Child(tmp_path, "file", point, target)
    assert child.wait_at() == point
    child.kill()
    expected = new if point == "after-rename" else old
    assert target.read_bytes() == expected
    # a rerun after the kill works, and clears the killed writer's temporary file
    Child(tmp_path, "file", "none", target).finish()
    assert target.read_bytes() == new
    assert temporaries(tmp_path) == []


def test_two_processes_writing_one_file_both_succeed_and_leave_one_whole_file(tmp_path):
    """200 writes each of the same file from two processes released together: no failure, no mixture, no leftovers."""
    target = tmp_path / "shared.txt"
    kids = [Child(tmp_path, "many", "barrier", target, TAG=tag) for tag in "AB"]
    for k in kids:
        assert k.wait_at() == "barrier"
    for k in kids:
        k.go()
    for k in kids:
        k.finish()
    assert target.read_text() in ("A" * 1000, "B" * 1000)
    assert temporaries(tmp_path) == []


@pytest.mark.parametrize("point, file", [("before-rename", "npz"), ("after-rename", "npz"), ("after-rename", "json")])
def test_kill_9_during_a_result_save_leaves_each_file_whole_and_the_pair_checked(point, file, tmp_path):
    """SimulationResult.save writes two files: killed between them, load() says so; otherwise old or new."""
    from symform import scenario
    from symform.errors import ResultFileError
    from symform.simulate import SimulationResult, simulate

    res = simulate(scenario.loads(TINY).formation("COM"), dt=1e-3, horizon=0.02, sample_every=10, backend="vm")
    res.meta["saved_by"] = "the old save"
    res.save(tmp_path / "src")
    res.save(tmp_path / "run")
    old = {s: (tmp_path / f"run.{s}").read_bytes() for s in ("npz", "json")}
    child = Child(tmp_path, "result", point, tmp_path / f"run.{file}", RESULT_SRC=tmp_path / "src",
                  RESULT_DST=tmp_path / "run")
    assert child.wait_at() == point
    child.kill()
    if point == "before-rename" and file == "npz":          # nothing renamed yet: the old pair, byte for byte
        assert {s: (tmp_path / f"run.{s}").read_bytes() for s in ("npz", "json")} == old
        assert SimulationResult.load(tmp_path / "run").meta["saved_by"] == "the old save"
    elif file == "npz":                                      # the new npz beside the old json: detected
        with pytest.raises(ResultFileError, match="different saves"):
            SimulationResult.load(tmp_path / "run")
    else:
        assert SimulationResult.load(tmp_path / "run").meta["saved_by"] == "the new save"
    Child(tmp_path, "result", "none", "-", RESULT_SRC=tmp_path / "src", RESULT_DST=tmp_path / "run").finish()
    again = SimulationResult.load(tmp_path / "run")           # a rerun after the kill works
    assert again.meta["saved_by"] == "the new save" and again.x[-1, 0] == res.x[-1, 0] + 1.0
    assert temporaries(tmp_path) == []


@needs_cc
@pytest.mark.parametrize("point", ["compiled", "before-rename", "after-rename"])
def test_kill_9_during_a_compile_then_a_rerun_works(point, tmp_path):
    cache = tmp_path / "cache"
    child = Child(tmp_path, "compile", point, ".so", SYMFORM_CACHE=cache, FN_NAME="killed_fn")
    assert child.wait_at() == point
    child.kill()
    libs = list(cache.glob("*.so"))
    for lib in libs:                                         # whatever is there is complete or rejected
        assert point == "after-rename" and native.check_entry(lib) is None
    again = compile_child(tmp_path, cache, "killed_fn")
    assert again["cached"] == (point == "after-rename")
    assert again["warnings"] == [], "a killed build leaves no entry, or a complete one: nothing to call damaged"
    assert not list(cache.glob("build-*")), "the killed build's folder is removed by the next build"
    assert native.check_entry(again["lib"], again["key"]) is None


def test_two_writers_of_one_folder_leave_one_complete_folder(tmp_path):
    """staged_dir (the report writer's swap) with real processes: never a mixture; a killed writer changes nothing."""
    target = tmp_path / "report"
    target.mkdir()
    (target / "notes.txt").write_text("the user's own file\n")          # not written by the writers: kept

    def tags():
        return {p.name: p.read_text().split()[0] for p in target.iterdir() if p.name != "notes.txt"}

    a = Child(tmp_path, "folder", "A:block", target)
    assert a.wait_at() == "A:block"                          # A has written a.txt in its stage, and waits
    Child(tmp_path, "folder", "B", target).finish()         # B writes everything and swaps in
    assert tags() == {"a.txt": "B", "b.txt": "B", "c.txt": "B"}
    a.go()
    a.finish()                                               # A completes later: its folder replaces B's whole
    assert tags() == {"a.txt": "A", "b.txt": "A", "c.txt": "A"}
    c = Child(tmp_path, "folder", "C:block", target)
    assert c.wait_at() == "C:block"
    c.kill()                                                 # killed mid-write: the folder is A's, untouched
    assert tags() == {"a.txt": "A", "b.txt": "A", "c.txt": "A"}
    assert len(list(tmp_path.glob(".report.stage-*"))) == 1  # C's stage, until the next writer
    Child(tmp_path, "folder", "D", target).finish()
    assert tags() == {"a.txt": "D", "b.txt": "D", "c.txt": "D"}
    assert (target / "notes.txt").read_text() == "the user's own file\n"
    assert temporaries(tmp_path) == [], "the killed writer's stage is removed by the next one"


# ====================================================================== full and read-only disks
def _simulate(cfg: Path, out: Path, *extra, preexec=None):
    return subprocess.run([sys.executable, "-m", "symform.cli", "simulate", "--config", str(cfg), "--out", str(out),
                           "--csv", *extra], env=env(SYMFORM_BACKEND="vm"), capture_output=True, text=True,
                          preexec_fn=preexec, timeout=300)


def _check_kept(out: Path, before: dict) -> None:
    """Every file there is the previous one byte for byte or a complete new one (loads); no temporary."""
    from symform.simulate import SimulationResult

    assert temporaries(out) == []
    for p in out.iterdir():
        if p.suffix == ".npz":
            if p.with_suffix(".json").exists():
                try:
                    SimulationResult.load(p)
                except Exception as exc:               # a pair from two saves is detected, each file whole
                    assert "different saves" in str(exc), exc
            else:
                np.load(p, allow_pickle=False).close()
        elif p.suffix == ".json":
            json.loads(p.read_text())
        elif p.name in before and p.read_bytes() != before[p.name]:
            assert p.suffix == ".csv" and p.read_text().count("\n") == before[p.name].decode().count("\n")


def test_simulate_on_a_full_disk_says_what_was_saved_and_exits_1(tmp_path):
    """The issue's third row: exit 1, the file and the space named, what was saved listed, nothing torn."""
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    disk = tmp_path / "disk"
    if _mount_tmpfs(disk, "size=2m"):
        kind, preexec = "tmpfs", None
    else:                                                     # an unprivileged stand-in: a file-size limit
        disk.mkdir(exist_ok=True)
        kind = "RLIMIT_FSIZE"

        def preexec():
            import resource

            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (6000, 6000))
    try:
        out = disk / "out"
        first = _simulate(cfg, out)
        assert first.returncode == 0, first.stderr
        before = {p.name: p.read_bytes() for p in out.iterdir()}
        if kind == "tmpfs":
            fill(disk, 12 * 1024)                             # room for a few of the ~60 kB the run writes
        r = _simulate(cfg, out, preexec=preexec) if kind == "RLIMIT_FSIZE" else _simulate(cfg, out)
        assert r.returncode == 1, (r.returncode, r.stderr)
        err = r.stderr.strip().splitlines()
        assert all(line.startswith("symform simulate: ") for line in err), err   # no traceback, no source lines
        reason = "No space left on device" if kind == "tmpfs" else "File too large"
        assert f"symform simulate: error: cannot write {out}/" in err[0] and reason in err[0], err
        assert "free there" in err[0]
        assert any(line.startswith("symform simulate: not saved: ") for line in err), err
        for line in err:
            if line.startswith("symform simulate: saved "):
                assert Path(line.split("saved ", 1)[1]).exists()
        _check_kept(out, before)
        if kind == "tmpfs":
            (disk / "filler").unlink()                        # room again: the rerun completes
            again = _simulate(cfg, out)
            assert again.returncode == 0, again.stderr
            _check_kept(out, before)
    finally:
        if kind == "tmpfs":
            subprocess.run(["umount", "-l", str(disk)], check=False)


def test_symform_warnings_are_one_line_without_source(tmp_path, monkeypatch, capsys):
    """The issue's stray `run_protocols(sc, ...)` line: a symform warning (here the VM fallback) prints one line."""
    from symform import cli, simulate as sim_mod

    monkeypatch.setenv("SYMFORM_CC", "no-such-compiler-symform")
    monkeypatch.setattr(native, "_COMPILER", {})
    monkeypatch.setattr(sim_mod, "_WARNED", set())
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    assert cli.main(["simulate", "--config", str(cfg), "--out", str(tmp_path / "out"), "--protocol", "COM"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("symform simulate: warning: symform: compiled path unavailable"), err


WRITERS = ["simulate", "report", "codegen", "analysis/faults"]


def _run_writer(writer: str, out: Path, capsys) -> tuple[int, str]:
    """One writer, in this process, writing to ``out``; returns (exit status, stderr)."""
    from symform import cli

    cfg = out.parent.parent / "tiny.toml"
    cfg.write_text(TINY)
    if writer == "simulate":
        rc = cli.main(["simulate", "--config", str(cfg), "--out", str(out)])
    elif writer == "report":
        rc = cli.main(["report", "--scenario", str(cfg), "--out", str(out), "--no-realisable", "--no-step-check"])
    elif writer == "codegen":
        rc = cli.main(["codegen", "--out", str(out)])
    else:
        sys.path.insert(0, str(ROOT / "analysis"))
        try:
            import faults as faults_script
        finally:
            sys.path.pop(0)
        rc = fileio.run_main(faults_script.main, ["--quick", "--sampled", "none", "--out", str(out), "link_loss"],
                             prog="analysis/faults.py")
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("writer", WRITERS)
def test_a_read_only_output_is_refused_with_its_path_and_exit_1(writer, read_only_dir, capsys, monkeypatch):
    monkeypatch.setenv("SYMFORM_BACKEND", "vm")
    ro, kind, reason = read_only_dir
    out = ro / "out"
    rc, err = _run_writer(writer, out, capsys)
    assert rc == 1, (kind, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"cannot write {out}" in lines[0] and reason in lines[0], (kind, lines)


@pytest.mark.parametrize("writer", [w if w != "analysis/faults" else pytest.param(w, marks=pytest.mark.slow)
                                    for w in WRITERS])                 # analysis/faults simulates first: ~10 s
def test_a_full_disk_fails_cleanly_for_every_writer(writer, small_disk, capsys, monkeypatch):
    """Each writer on a full tmpfs: exit 1, the path and the space named, the previous files untouched."""
    monkeypatch.setenv("SYMFORM_BACKEND", "vm")
    out = small_disk / "out"
    out.mkdir()
    (out / "previous.txt").write_text("written before\n")
    fill(small_disk, 0)
    if writer == "report":                                    # the real report, without the slow parts
        from symform import scenario
        from symform.report import paper

        with pytest.raises(fileio.OutputError) as e:
            paper.build(scenario.loads(TINY), out, progress=None, realisable=False, step_check_runs=False,
                        verify=False)
        rc, err = 1, str(e.value)
        assert str(e.value.path).startswith(str(out)), "expected the path in the report folder, not the stage"
    else:
        rc, err = _run_writer(writer, out, capsys)
    assert rc == 1, err
    assert "No space left on device" in err and str(out) in err, err
    assert (out / "previous.txt").read_text() == "written before\n"
    assert temporaries(small_disk) == []


# ====================================================================== two real reports (slow)
@pytest.mark.slow
def test_two_report_processes_writing_one_folder_leave_one_complete_report(tmp_path):
    """Report A is held while it writes its figures; report B runs whole; then A finishes: A's report, whole."""
    out = tmp_path / "report"
    code = textwrap.dedent("""
        import sys
        from symform import scenario
        from symform.report import paper
        name, block = sys.argv[1], sys.argv[2] == "block"
        sc = scenario.loads(open(sys.argv[3]).read().replace('name = "tiny"', f'name = "{name}"'))
        def progress(line):
            if block and line == "writing figures":
                print("AT figures", flush=True); sys.stdin.readline()
        paper.build(sc, sys.argv[4], progress=progress, realisable=False, step_check_runs=False, verify=False)
    """)
    (tmp_path / "rep.py").write_text(code)
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)

    def start(name, block):
        return subprocess.Popen([sys.executable, str(tmp_path / "rep.py"), name, block, str(cfg), str(out)],
                                env=env(SYMFORM_BACKEND="vm"), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)

    a = start("tiny-a", "block")
    assert a.stdout.readline().strip() == "AT figures"
    b = start("tiny-b", "no")
    assert b.wait(timeout=600) == 0, b.stderr.read()
    assert json.loads((out / "metrics.json").read_text())["scenario"] == "tiny-b"
    a.stdin.write("go\n")
    a.stdin.flush()
    assert a.wait(timeout=600) == 0, a.stderr.read()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scenario"] == "tiny-a"
    assert "scenario `tiny-a`" in (out / "report.md").read_text()
    assert "tiny-a" in (out / "report.html").read_text()
    assert temporaries(tmp_path) == []


@pytest.mark.slow
@needs_cc
def test_symform_simulate_after_a_truncated_library_rebuilds_and_completes(tmp_path):
    """The issue's first row end to end: `symform simulate` on the compiled path, its library truncated."""
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    cache = tmp_path / "cache"

    def run():
        return subprocess.run([sys.executable, "-m", "symform.cli", "simulate", "--config", str(cfg), "--protocol",
                               "COM", "--out", str(tmp_path / "out")], env=env(SYMFORM_CACHE=cache,
                              SYMFORM_BACKEND="native"), capture_output=True, text=True, timeout=600)

    first = run()
    assert first.returncode == 0, first.stderr
    (lib,) = cache.glob("*.so")
    with open(lib, "r+b") as fh:
        fh.truncate(1000)
    again = run()
    assert again.returncode == 0, (again.returncode, again.stderr)        # was: Bus error, 135
    err = again.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("symform simulate: warning: ") and str(lib) in err[0], err
    assert "wrote" in again.stdout and native.check_entry(lib) is None
